"""The application layer: the ``vhr`` command's groups, the demo, ``--subject`` specs.

The top of the dependency order (io, backend -> stage -> subject, hardware -> render ->
recon, meso, relight -> commands): modules here may import every layer below, and no
layer below imports them. One module per command group (``vhr.commands.<group>``), each
with ``register(subparsers, groups)``; :mod:`vhr.commands.common` holds what the groups
share; :mod:`vhr.cli` builds the parser from :data:`GROUPS`.
"""

# The command groups, in ``vhr --help`` order.
GROUPS = ("olat", "relight", "view", "scene", "validate", "stage", "demo", "subject", "dome", "recon", "meso")
