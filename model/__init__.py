"""etdac.model."""
