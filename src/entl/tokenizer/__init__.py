"""tokenizer stage (see DESIGN.md)."""
