"""Figures and reports from tables and arrays; never runs a simulation.

Imports :mod:`auvjax.systems` (input names and units) and nothing of :mod:`auvjax.sim`.
"""
