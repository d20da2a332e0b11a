"""Questions asked of a System: sweep specs and runs, the paper's reproduction, the theorem's
check, ISS curves, validity regions, worst-case search, trajectories of single cases, benchmarks.

Upper layer: imports :mod:`auvjax.viz`, :mod:`auvjax.sim` and :mod:`auvjax.systems`.
"""
