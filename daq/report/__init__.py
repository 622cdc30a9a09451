"""`daq report`: one run file as a static page of figures and tables (`DIR/index.html`).

Modules, one job each: `data` reads the optional parts of a run file (acquisition columns,
events, recorded campaign, saved calibrations); `options` decides the identification's options;
`content` makes the identification and gathers what the page shows; `figures_calibration` and
`figures_run` draw the figures headless (`render`: matplotlib's Agg canvas); `html_tables` and
`html` write the page; `build` turns the content into files; `output` checks and writes the
directory.
"""
