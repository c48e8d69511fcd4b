"""Controller names (kept free of heavy imports so the CLI can list them without loading torch)."""

NAMES = ("armor", "armor-ekf", "armor-v1", "armor-teacher", "baseline-rl", "rarl", "hrp", "pid", "pid-ekf",
         "armor-zs-gps", "armor-zs-gyro")
