# The SITL and ARMOR wired as PX4 SITL and a companion computer are: the SITL's offboard link
# binds 14580 and sends to 127.0.0.1:14540, where `armor-mav connect` listens. The armor service
# shares the sitl service's network namespace, so 127.0.0.1 is the same loopback for both and
# nothing leaves the containers. Flight logs (MCAP) land in ./logs.
#
#   docker compose up --build        # fly ARMOR through the GPS-spoofing scenario
#   docker compose down
#
# A ground station on the host cannot reach the SITL's GCS link (it sends to 127.0.0.1:14550
# inside the namespace); on Linux add `network_mode: host` to the sitl service for that.
services:
  sitl:
    build: .
    image: armor-mav:latest
    # --injection observation: the spoof hits only what the companion reads (the paper's setting); drop it
    # to spoof the autopilot's own estimator as well, as a real GPS spoofer does (`armor-mav demo`'s default).
    command: ["sitl", "--scenario", "simulator/scenarios/gps_drift.toml", "--injection", "observation",
              "--truth-on-companion", "--seed", "1"]
    stop_signal: SIGTERM

  armor:
    image: armor-mav:latest
    depends_on:
      - sitl
    network_mode: "service:sitl"
    command: ["connect", "udpin:127.0.0.1:14540", "--controller", "armor-ekf", "--takeoff", "5",
              "--goal", "20,0,-5", "--fly-for", "40", "--land-at-end", "--log-dir", "/logs"]
    volumes:
      - ./logs:/logs
    stop_signal: SIGTERM
    stop_grace_period: 10s
