# Adaptive scanning on the cavity workpiece: the predefined pass is the planar raster
# over the mold's top (it sees the rim; the cavity floor is out of range, the walls
# hidden).  `scancell scan --scenario scenarios/mold_adaptive.yaml --adaptive`.
workpiece: mold
pattern: planar
dt_s: 0.2
standoff_mm: 150
trigger_hz: 25
