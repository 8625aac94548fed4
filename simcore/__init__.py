"""simcore: a hybrid Euler-Lagrange solver for multi-scale granular materials.

After Gao, Li, Hao and Qin, "Simulating Multi-scale, Granular Materials and Their
Transitions with a Hybrid Euler-Lagrange Solver" (IEEE TVCG). The solver runs headless;
the Blender add-on in ``blender_addon/`` talks to it only through scene files and caches.
"""

__version__ = "0.1.0"
