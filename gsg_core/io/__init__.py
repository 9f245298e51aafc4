"""Files: the map format (store, PLY), atomic writes, frame-source building blocks, recordings,
synthetic sequences on disk and pictures of a map."""
