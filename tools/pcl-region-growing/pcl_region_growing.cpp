// Runs PCL 1.13's pcl::RegionGrowing (smooth mode) on a PCD that carries its own normals
// and curvature (fields x y z normal_x normal_y normal_z curvature), so that a port can be
// compared with it on identical normals; `flow`'s `cluster.region_growing` parity test
// reads what this writes (plugins/tests/data/reference/region_growing/).
//
// Usage: pcl_region_growing IN.pcd OUT.csv NEIGHBOURS SMOOTHNESS_DEG CURVATURE_THRESHOLD
//                           [RESIDUAL=0 (off)] [MIN_SIZE=1] [MAX_SIZE=unlimited]
// OUT.csv: one line per region in PCL's output order, its point indices ascending, comma
// separated. Prints one JSON line: the point count, the region count and the sizes.
#include <pcl/io/pcd_io.h>
#include <pcl/point_types.h>
#include <pcl/search/kdtree.h>
#include <pcl/segmentation/region_growing.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <cstdio>
#include <limits>
#include <string>
#include <vector>

int main(int argc, char** argv) {
  if (argc < 6) {
    std::fprintf(stderr,
                 "usage: %s IN.pcd OUT.csv NEIGHBOURS SMOOTHNESS_DEG CURVATURE_THRESHOLD "
                 "[RESIDUAL=0] [MIN_SIZE=1] [MAX_SIZE]\n",
                 argv[0]);
    return 2;
  }
  const std::string in = argv[1], out = argv[2];
  const unsigned neighbours = std::stoul(argv[3]);
  const double smoothness_deg = std::stod(argv[4]);
  const double curvature = std::stod(argv[5]);
  const double residual = argc > 6 ? std::stod(argv[6]) : 0.0;
  const unsigned long min_size = argc > 7 ? std::stoul(argv[7]) : 1;
  const unsigned long max_size =
      argc > 8 ? std::stoul(argv[8]) : std::numeric_limits<pcl::uindex_t>::max();

  pcl::PointCloud<pcl::PointXYZ>::Ptr points(new pcl::PointCloud<pcl::PointXYZ>);
  pcl::PointCloud<pcl::Normal>::Ptr normals(new pcl::PointCloud<pcl::Normal>);
  if (pcl::io::loadPCDFile(in, *points) < 0 || pcl::io::loadPCDFile(in, *normals) < 0) {
    std::fprintf(stderr, "cannot read %s\n", in.c_str());
    return 1;
  }

  // One extraction from scratch (search tree included), as flow's `region_growing` builds
  // its own index; with REPS=N in the environment it runs N times and prints the median.
  auto extract = [&]() {
    pcl::search::KdTree<pcl::PointXYZ>::Ptr tree(new pcl::search::KdTree<pcl::PointXYZ>);
    pcl::RegionGrowing<pcl::PointXYZ, pcl::Normal> rg;
    rg.setInputCloud(points);
    rg.setInputNormals(normals);
    rg.setSearchMethod(tree);
    rg.setNumberOfNeighbours(neighbours);
    // Degrees to radians as flow does (f64 `to_radians`: deg * (pi / 180)), then PCL's float.
    rg.setSmoothnessThreshold(static_cast<float>(smoothness_deg * (M_PI / 180.0)));
    rg.setCurvatureThreshold(static_cast<float>(curvature));
    if (residual > 0.0) {
      rg.setResidualTestFlag(true);
      rg.setResidualThreshold(static_cast<float>(residual));
    }
    rg.setMinClusterSize(static_cast<pcl::uindex_t>(min_size));
    rg.setMaxClusterSize(static_cast<pcl::uindex_t>(max_size));
    std::vector<pcl::PointIndices> found;
    rg.extract(found);
    return found;
  };
  const char* reps_env = std::getenv("REPS");
  const int reps = reps_env ? std::max(1, std::atoi(reps_env)) : 1;
  std::vector<double> ms;
  std::vector<pcl::PointIndices> regions;
  for (int k = 0; k < reps; ++k) {
    const auto t0 = std::chrono::steady_clock::now();
    regions = extract();
    ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0)
                     .count());
  }
  std::sort(ms.begin(), ms.end());

  std::FILE* f = std::fopen(out.c_str(), "w");
  if (!f) {
    std::fprintf(stderr, "cannot write %s\n", out.c_str());
    return 1;
  }
  for (const auto& r : regions) {
    for (std::size_t i = 0; i < r.indices.size(); ++i)
      std::fprintf(f, i ? ",%d" : "%d", r.indices[i]);
    std::fputc('\n', f);
  }
  std::fclose(f);

  std::printf("{\"points\": %zu, \"regions\": %zu, \"sizes\": [", points->size(), regions.size());
  for (std::size_t i = 0; i < regions.size(); ++i)
    std::printf(i ? ", %zu" : "%zu", regions[i].indices.size());
  std::printf("], \"median_ms\": %.4f, \"reps\": %d}\n", ms[ms.size() / 2], reps);
  return 0;
}
