"""The Taichi solver: the state, Algorithm 1's substep and the shared operators; the phases in phases/."""
