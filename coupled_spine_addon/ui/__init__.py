"""What the user sees and clicks: stored properties, panels, lists and operators."""
