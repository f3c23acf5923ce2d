# A sphere scanned along a spiral from near the top down to the equator.
workpiece: sphere
pattern: sphere
table: !SimTable {}
