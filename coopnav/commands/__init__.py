"""Sub-commands of the ``coopnav`` CLI, one module per area.

Each module defines ``register(subparsers)`` that adds its commands (with ``set_defaults(
func=...)``); :mod:`coopnav.cli` calls them in the order of :data:`MODULES`. Command functions
take the parsed ``args`` and return an exit status; they raise ``ValueError``/``OSError`` with a
message naming the file/line/field or parameter for bad input (the CLI prints it, exit 1).
Shared output helpers (one JSON object on stdout, tables on stderr) are in :mod:`coopnav.cli`.
"""

MODULES = (
    "coopnav.commands.vision",
    "coopnav.commands.templates",
    "coopnav.commands.estimate",
    "coopnav.commands.pipeline",
)
