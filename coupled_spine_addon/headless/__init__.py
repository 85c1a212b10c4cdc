"""The command line (``python -m coupled_spine_addon``, ``blender --command``): bake, solve,
demo and farm jobs, sharing :mod:`.common`."""
