"""etdac.integrators."""
