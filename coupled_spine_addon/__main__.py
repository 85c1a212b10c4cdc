"""``python -m coupled_spine_addon``: the headless commands with the ``bpy`` module.

Registers the add-on, runs the command (:mod:`.headless.cli`; ``--help`` lists them) and
unregisters it before exiting (the ``bpy`` 4.5 module hangs at interpreter exit while Python
classes or handlers are registered).
"""

import sys

from . import register, unregister
from .headless.cli import MODULE, main

if __name__ == "__main__":
    register()
    try:
        code = main(sys.argv[1:], MODULE)
    finally:
        unregister()
    sys.exit(code)
