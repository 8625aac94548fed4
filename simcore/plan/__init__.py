"""Planning a bake before it runs: the memory estimate and the particle census (no Taichi)."""
