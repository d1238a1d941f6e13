"""etdac.reports."""
