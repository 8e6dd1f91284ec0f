"""Mars surfaces: feature models, presets, elevation models, shading and hazard truth."""
