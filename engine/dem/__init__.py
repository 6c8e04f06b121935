"""The DEM simulator: multi-sphere clumps, Hertz–Mindlin contact, walls, rigid-body integration."""
