"""expert stage (see DESIGN.md)."""
