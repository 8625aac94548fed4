"""Placement and shape on the host: transforms, keyframes, world bounds, the seeding lattice, SDFs."""
