"""The operators, one module per subject (goals, adoption, bake, periodic paths)."""
