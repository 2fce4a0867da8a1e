// Reference run for bench/ndt_vs_pcl: pcl::NormalDistributionsTransform on a list of scans.
//
// usage: pcl_ndt MAP.pcd JOBS.txt OUT.csv RESOLUTION STEP_SIZE MAX_ITER TRANS_EPS ROT_EPS OUTLIER_RATIO
// JOBS.txt: one line per scan: "<scan.pcd> m00 m01 ... m33" (initial guess, row-major 4x4).
// OUT.csv:  index,seconds,cpu_seconds,converged,iterations,fitness_score,trans_likelihood,m00..m33
// Only align() is timed; the target cells are built once before the loop (timed separately), and
// one untimed warm-up alignment pays for lazily built structures.
#include <chrono>
#include <ctime>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <sstream>
#include <string>
#include <vector>

#include <pcl/io/pcd_io.h>
#include <pcl/point_types.h>
#include <pcl/registration/ndt.h>

using Cloud = pcl::PointCloud<pcl::PointXYZ>;

struct Job {
  std::string path;
  Eigen::Matrix4f guess;
};

static std::vector<Job> read_jobs(const std::string& file) {
  std::vector<Job> jobs;
  std::ifstream in(file);
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty()) continue;
    std::istringstream ss(line);
    Job job;
    ss >> job.path;
    for (int i = 0; i < 16; ++i) ss >> job.guess(i / 4, i % 4);
    if (!ss) throw std::runtime_error("bad job line: " + line);
    jobs.push_back(job);
  }
  return jobs;
}

// CPU time of the process: robust to other processes competing for the cores.
static double cpu_seconds() {
  timespec ts;
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

static Cloud::Ptr load(const std::string& path) {
  Cloud::Ptr cloud(new Cloud);
  if (pcl::io::loadPCDFile<pcl::PointXYZ>(path, *cloud) < 0) throw std::runtime_error("cannot read " + path);
  return cloud;
}

int main(int argc, char** argv) {
  if (argc != 10) {
    std::cerr << "usage: pcl_ndt MAP.pcd JOBS.txt OUT.csv RESOLUTION STEP_SIZE MAX_ITER TRANS_EPS ROT_EPS "
                 "OUTLIER_RATIO\n";
    return 2;
  }
  try {
    using clock = std::chrono::steady_clock;
    Cloud::Ptr map = load(argv[1]);
    std::vector<Job> jobs = read_jobs(argv[2]);
    pcl::NormalDistributionsTransform<pcl::PointXYZ, pcl::PointXYZ> ndt;
    ndt.setResolution(std::stof(argv[4]));
    ndt.setStepSize(std::stod(argv[5]));
    ndt.setMaximumIterations(std::stoi(argv[6]));
    ndt.setTransformationEpsilon(std::stod(argv[7]));
    ndt.setTransformationRotationEpsilon(std::stod(argv[8]));
    ndt.setOulierRatio(  // sic: PCL 1.13 spells it so
        std::stod(argv[9]));
    auto t0 = clock::now();
    ndt.setInputTarget(map);
    double target_s = std::chrono::duration<double>(clock::now() - t0).count();
    std::cerr << "pcl_ndt: target cells built in " << target_s << " s from " << map->size() << " points\n";

    std::vector<Cloud::Ptr> scans;
    for (const auto& job : jobs) scans.push_back(load(job.path));
    Cloud aligned;
    if (!scans.empty()) {
      ndt.setInputSource(scans[0]);
      ndt.align(aligned, jobs[0].guess);
    }
    std::ofstream out(argv[3]);
    out << std::setprecision(12);
    out << "index,seconds,cpu_seconds,converged,iterations,fitness_score,trans_likelihood";
    for (int i = 0; i < 16; ++i) out << ",m" << i / 4 << i % 4;
    out << "\n";
    for (std::size_t k = 0; k < jobs.size(); ++k) {
      ndt.setInputSource(scans[k]);
      auto start = clock::now();
      double cpu_start = cpu_seconds();
      ndt.align(aligned, jobs[k].guess);
      double cpu = cpu_seconds() - cpu_start;
      double secs = std::chrono::duration<double>(clock::now() - start).count();
      Eigen::Matrix4f m = ndt.getFinalTransformation();
      out << k << "," << secs << "," << cpu << "," << ndt.hasConverged() << "," << ndt.getFinalNumIteration() << ","
          << ndt.getFitnessScore() << "," << ndt.getTransformationLikelihood();
      for (int i = 0; i < 16; ++i) out << "," << m(i / 4, i % 4);
      out << "\n";
    }
  } catch (const std::exception& e) {
    std::cerr << "pcl_ndt: error: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
