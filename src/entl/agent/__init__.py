"""agent stage (see DESIGN.md)."""
