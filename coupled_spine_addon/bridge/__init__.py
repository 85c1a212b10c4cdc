"""Blender <-> solver: the scene read into a plain description, goals, the pose read and
written, channels, building and adopting rigs, bone renames and keyframes."""
