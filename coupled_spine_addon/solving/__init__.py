"""Solving the armatures: one :class:`.armature.ArmatureSolving` per armature, the live
handlers, the bake and periodic-path engines, settling."""
