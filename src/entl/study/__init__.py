"""The study (``entl study``): baselines, ablations, scaling and seed sensitivity over a grid of
rows × seeds, aggregated into the paper's tables with 95% intervals over seeds.

``presets`` names the rows and study presets, ``runner`` trains and evaluates the grid
resumably, ``aggregate`` turns per-cell results into ``study.json``, ``study.md`` and two plots.
"""
