"""gsg evaluation modules."""
