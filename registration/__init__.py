"""Point-set rigid registration, error prediction (FRE, TRE), surface refinement and frames. Headless: numpy, scipy, trimesh only."""
