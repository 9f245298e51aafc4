"""gsg bench modules."""
