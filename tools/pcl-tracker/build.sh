#!/bin/sh
# Builds against Debian bookworm's libpcl-dev 1.13 (apt-get install -y libpcl-dev).
set -e
cd "$(dirname "$0")"
g++ -O2 -std=c++17 -fopenmp -I/usr/include/pcl-1.13 -I/usr/include/eigen3 \
  pcl_tracker_bench.cpp -o pcl_tracker_bench \
  -lpcl_io -lpcl_tracking -lpcl_search -lpcl_kdtree -lpcl_octree -lpcl_filters -lpcl_common
