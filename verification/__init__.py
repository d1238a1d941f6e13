"""etdac.verification."""
