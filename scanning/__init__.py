"""scancell.scanning: what a scan is worth and how to make it whole.

Pure numpy + scipy (+ libigl for the exact point-to-mesh distances); no Drake import
(``python -c "import scancell.scanning"`` loads no pydrake).  The Drake half -- the
probe system and the scans run in a diagram -- lives in ``scancell.diagrams``
(``probe``, ``scanning``).

- ``alignment``: laser profiles -> points in the probe frame -> one cloud in the
  workpiece frame, with the latched arm pose and table angle;
- ``point_cloud``: the cloud, its files, the rendered surface mesh, distances,
  coverage;
- ``evaluation``: a scan's accuracy and coverage, the summary and the output files;
- ``adaptive``: the surface a scan missed and new locations aimed at it.
"""
