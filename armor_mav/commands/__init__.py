"""One module per ``armor-mav`` sub-command; each defines ``register(subparsers)``.

The CLI discovers them with pkgutil, so adding a command is adding a module here.
Modules must import heavy dependencies (simulator, training, torch) inside their
handlers, not at module level, so ``armor-mav --help`` stays fast.
"""
