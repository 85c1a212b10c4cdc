"""``python -m coupled_spine_addon``: the headless commands with the ``bpy`` module.

See :mod:`.cli`; ``python -m coupled_spine_addon --help`` lists the commands.
"""

import sys

from .headless.cli import MODULE, main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:], MODULE))
