#!/bin/sh
# Builds against Debian bookworm's libpcl-dev 1.13 (apt-get install -y libpcl-dev).
set -e
cd "$(dirname "$0")"
g++ -O2 -std=c++17 -I/usr/include/pcl-1.13 -I/usr/include/eigen3 \
  pcl_region_growing.cpp -o pcl_region_growing \
  -lpcl_io -lpcl_segmentation -lpcl_search -lpcl_kdtree -lpcl_common -lflann_cpp
