"""peginsert.components."""
