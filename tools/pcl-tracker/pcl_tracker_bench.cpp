// Times PCL 1.13's KLD-adaptive particle filter (the OpenMP tracker of PCL's tracking
// tutorial) on the data `cargo bench -p flow-plugins --bench track` measures, dumped by
// that bench with FLOW_TRACK_DUMP=DIR: DIR/scene.pcd, DIR/reference.pcd (relative to its
// centroid) and DIR/pose.txt (x y z roll pitch yaw of the start estimate).
//
// Usage: pcl_tracker_bench DIR [particles=1000] [reps=20] [threads=2]
// Prints one JSON line with the median, min and max time of one `compute()` (resample,
// weight, update), after one warm-up step that only weights, as flow's bench does.
#include <pcl/io/pcd_io.h>
#include <pcl/point_types.h>
#include <pcl/search/octree.h>
#include <pcl/tracking/approx_nearest_pair_point_cloud_coherence.h>
#include <pcl/tracking/distance_coherence.h>
#include <pcl/tracking/kld_adaptive_particle_filter_omp.h>
#include <pcl/tracking/tracking.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <string>
#include <vector>

using Point = pcl::PointXYZ;
using Particle = pcl::tracking::ParticleXYZRPY;
using Tracker = pcl::tracking::KLDAdaptiveParticleFilterOMPTracker<Point, Particle>;

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: %s DIR [particles] [reps] [threads]\n", argv[0]);
    return 2;
  }
  const std::string dir = argv[1];
  const int particles = argc > 2 ? std::stoi(argv[2]) : 1000;
  const int reps = argc > 3 ? std::stoi(argv[3]) : 20;
  const int threads = argc > 4 ? std::stoi(argv[4]) : 2;
  pcl::PointCloud<Point>::Ptr scene(new pcl::PointCloud<Point>);
  pcl::PointCloud<Point>::Ptr reference(new pcl::PointCloud<Point>);
  if (pcl::io::loadPCDFile(dir + "/scene.pcd", *scene) < 0 ||
      pcl::io::loadPCDFile(dir + "/reference.pcd", *reference) < 0) {
    return 1;
  }
  float pose[6] = {0, 0, 0, 0, 0, 0};
  std::ifstream in(dir + "/pose.txt");
  for (float& v : pose) in >> v;

  // The tutorial's settings, with flow's bench's particle count and epsilon (so that
  // the KLD bound does not stop the resampling before `particles`).
  std::vector<double> step(6, 0.015 * 0.015);
  for (int k = 3; k < 6; ++k) step[k] *= 40.0;
  Tracker::Ptr tracker(new Tracker(threads));
  tracker->setMaximumParticleNum(particles);
  tracker->setParticleNum(particles);
  tracker->setDelta(0.99);
  tracker->setEpsilon(0.001);
  tracker->setBinSize(Particle(0.1f, 0.1f, 0.1f, 0.1f, 0.1f, 0.1f));
  tracker->setStepNoiseCovariance(step);
  tracker->setInitialNoiseCovariance(std::vector<double>(6, 0.00001));
  tracker->setInitialNoiseMean(std::vector<double>(6, 0.0));
  tracker->setIterationNum(1);
  tracker->setResampleLikelihoodThr(0.0);
  tracker->setUseNormal(false);
  tracker->setTrans(pcl::getTransformation(pose[0], pose[1], pose[2], pose[3], pose[4], pose[5]));
  tracker->setReferenceCloud(reference);

  using Coherence = pcl::tracking::ApproxNearestPairPointCloudCoherence<Point>;
  Coherence::Ptr coherence(new Coherence);
  coherence->addPointCoherence(pcl::tracking::DistanceCoherence<Point>::Ptr(
      new pcl::tracking::DistanceCoherence<Point>));
  coherence->setSearchMethod(pcl::search::Octree<Point>::Ptr(new pcl::search::Octree<Point>(0.01)));
  coherence->setMaximumDistance(0.01);
  tracker->setCloudCoherence(coherence);

  tracker->setInputCloud(scene);
  tracker->compute();  // warm-up: the first step initialises and weights
  std::vector<double> ms;
  for (int r = 0; r < reps; ++r) {
    tracker->setInputCloud(scene);
    auto t0 = std::chrono::steady_clock::now();
    tracker->compute();
    auto t1 = std::chrono::steady_clock::now();
    ms.push_back(std::chrono::duration<double, std::milli>(t1 - t0).count());
  }
  std::sort(ms.begin(), ms.end());
  std::printf(
      "{\"tool\": \"pcl-1.13\", \"op\": \"particle_filter_step\", \"particles\": %zu, "
      "\"reference_points\": %zu, \"input_points\": %zu, \"threads\": %d, "
      "\"median_ms\": %.3f, \"min_ms\": %.3f, \"max_ms\": %.3f, \"reps\": %d}\n",
      tracker->getParticles()->size(), reference->size(), scene->size(), threads,
      ms[ms.size() / 2], ms.front(), ms.back(), reps);
  return 0;
}
