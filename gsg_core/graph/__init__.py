"""The scene graph: categories from the LLM, support edges, language retrieval, floor plans."""
