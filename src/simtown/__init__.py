"""simtown: a procedural driving world written in nuScenes format (the embedded default dataset)."""
