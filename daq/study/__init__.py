"""Monte-Carlo studies (`daq study`): a grid of synthetic campaigns and identifications, run on
Dask, gathered into one table and a few figures.

One module per job: `study_file` (the study file, validated), `grid` (the cells of the grid and
their seeds), `simulator` (the simulated rig a cell measures), `task` (one cell, a pure
function), `run` (the cells on a Dask cluster), `results` (the table as CSV and JSON),
`figures` (the PNG figures).
"""
