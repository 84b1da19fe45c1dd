#!/bin/sh
# Regenerates plugins/tests/data/reference/region_growing/ with PCL 1.13 (run from the
# repository root after tools/pcl-region-growing/build.sh). Three settings per cluster:
#   default:  PCL's defaults, 30 neighbours, 30°, curvature 0.05, every region kept
#   tutorial: PCL's tutorial, 30 neighbours, 3°, curvature 1.0, every region kept
#   residual: 20 neighbours, 15°, curvature 0.1, residual R (0.5 mm on the ToF pipes,
#             5 mm on the lidar car), regions of 5 to 1000 points
set -e
REF=${REF:-../shared/data/reference}
OUT=${OUT:-plugins/tests/data/reference/region_growing}
RG=${RG:-tools/pcl-region-growing/pcl_region_growing}
mkdir -p "$OUT"
for c in pipe_a pipe_b car; do
  in="$REF/cluster_${c}_normals.pcd"
  case $c in car) r=0.005 ;; *) r=0.0005 ;; esac
  "$RG" "$in" "$OUT/${c}_default.csv" 30 30 0.05 > /dev/null
  "$RG" "$in" "$OUT/${c}_tutorial.csv" 30 3 1.0 > /dev/null
  "$RG" "$in" "$OUT/${c}_residual.csv" 20 15 0.1 $r 5 1000 > /dev/null
done
echo "PCL $(dpkg-query -W -f='${Version}' libpcl-dev)"
