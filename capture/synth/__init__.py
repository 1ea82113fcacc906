"""Virtual capture rig: renders recordings of a known motion (our ground truth)."""
