// cfrp-bench fusion: FusionMap insertion rate (1 and 2 threads), bytes per stored voxel, and a
// streamed run of --stream measurements (default 1e8; the acceptance figure is --stream 1e9).
//
// Measurements come from a Complex Part coverage scan (sim::plan_path, 0.15 m stand-off, an
// 800 × 400 px camera with fx = 1000 px, 125 fps) without rendering: per frame, a grid of
// `per_frame` pixels (a per-frame sub-pixel offset so that consecutive frames interleave) is
// shot from the camera onto the plane through the footprint centre and dropped onto the mesh
// through a top-view face index (0.3 mm cells, built by rasterising the up-facing faces); the
// point is then put exactly on that face's plane, with the face normal, the distance to the
// camera, the view inclination, the fibre direction of a smooth field (per face) and a
// pseudo-random confidence. per_frame = N / frames so that N measurements span the whole scan.
// Pixel order within a frame is row-major, as a registration set delivers it.
//
// The view inclination is computed once per run of consecutive pixels on the same face (it
// depends only on the face and the frame).
//
// Stream: generated on the fly in batches of whole frames of about --batch measurements (both
// threads generate, then both insert; nothing is kept but the map) — seconds, peak RSS
// (getrusage), voxels. --density sets the pixel grid independently of --stream, so that e.g.
// --stream 1e8 --density 1e9 runs the first tenth of the acceptance stream. Insert rate: a window
// of
// --window consecutive measurements from the middle of the scan, generated once into memory,
// inserted into an empty map --repeat times with 1 and with 2 threads (median time; the
// generation is not timed). bytes_per_voxel = FusionMap::memory_bytes() / voxels after the
// stream.
#include <sys/resource.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <vector>

#include "bench/benches.h"
#include "geometry/camera.h"
#include "mapping/fusion_map.h"
#include "sim/parts.h"
#include "sim/scan_path.h"

namespace cfrp::bench {
namespace {

using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

// Face index of the top view: per 0.3 mm cell, the highest up-facing face over its centre.
struct TopView {
  double x0 = 0, y0 = 0, h = 0.0003, inv_h = 1 / 0.0003;
  int nx = 0, ny = 0;
  std::vector<std::int32_t> face;          // -1: none
  std::vector<Eigen::Vector3f> plane;      // z = a x + b y + c per face
  std::vector<Eigen::Vector3f> direction;  // fibre axis per face (smooth field at the centroid)
  std::vector<float> azimuth;              // ψ of that axis in the face's tangent basis
  const geometry::TriangleMesh* mesh = nullptr;

  explicit TopView(const geometry::TriangleMesh& m) : mesh(&m) {
    const auto& b = m.bounds();
    x0 = b.min.x();
    y0 = b.min.y();
    nx = static_cast<int>(std::ceil(b.size().x() * inv_h)) + 1;
    ny = static_cast<int>(std::ceil(b.size().y() * inv_h)) + 1;
    face.assign(static_cast<std::size_t>(nx) * static_cast<std::size_t>(ny), -1);
    std::vector<float> zbuf(face.size(), -1e30f);
    plane.assign(m.num_faces(), Eigen::Vector3f::Zero());
    direction.assign(m.num_faces(), Eigen::Vector3f::UnitX());
    azimuth.assign(m.num_faces(), 0.f);
    for (std::size_t f = 0; f < m.num_faces(); ++f) {
      // Smooth fibre field ψ(x, y) in the tangent basis of +X projected on the face plane.
      const int fi = static_cast<int>(f);
      const Eigen::Vector3f c = (m.vertex(fi, 0) + m.vertex(fi, 1) + m.vertex(fi, 2)) / 3;
      const Eigen::Vector3f n = m.face_normals()[f];
      const float psi = 0.4f + 0.3f * std::sin(20.f * c.x()) * std::cos(15.f * c.y());
      Eigen::Vector3f t1 = Eigen::Vector3f::UnitX() - n.x() * n;
      if (t1.norm() < 0.1f) t1 = Eigen::Vector3f::UnitY() - n.y() * n;
      t1.normalize();
      const Eigen::Vector3f t2 = n.cross(t1);
      direction[f] = std::cos(psi) * t1 + std::sin(psi) * t2;
      azimuth[f] = psi;
    }
    for (std::size_t f = 0; f < m.num_faces(); ++f) {
      const Eigen::Vector3f n = m.face_normals()[f];
      if (n.z() < 0.05f) continue;
      const int fi = static_cast<int>(f);
      const Eigen::Vector3d a = m.vertex(fi, 0).cast<double>(), b1 = m.vertex(fi, 1).cast<double>(),
                            c1 = m.vertex(fi, 2).cast<double>();
      // plane: n·(p − a) = 0 → z = a.z − (n.x (x − a.x) + n.y (y − a.y)) / n.z
      const double pa = -n.x() / n.z(), pb = -n.y() / n.z();
      const double pc = a.z() - pa * a.x() - pb * a.y();
      plane[f] =
          Eigen::Vector3f(static_cast<float>(pa), static_cast<float>(pb), static_cast<float>(pc));
      const double lo_x = std::min({a.x(), b1.x(), c1.x()}),
                   hi_x = std::max({a.x(), b1.x(), c1.x()});
      const double lo_y = std::min({a.y(), b1.y(), c1.y()}),
                   hi_y = std::max({a.y(), b1.y(), c1.y()});
      const int i0 = std::max(0, static_cast<int>(std::ceil((lo_x - x0) * inv_h - 0.5)));
      const int i1 = std::min(nx - 1, static_cast<int>(std::floor((hi_x - x0) * inv_h - 0.5)));
      const int j0 = std::max(0, static_cast<int>(std::ceil((lo_y - y0) * inv_h - 0.5)));
      const int j1 = std::min(ny - 1, static_cast<int>(std::floor((hi_y - y0) * inv_h - 0.5)));
      const auto edge = [](const Eigen::Vector3d& p, const Eigen::Vector3d& q, double x, double y) {
        return (q.x() - p.x()) * (y - p.y()) - (q.y() - p.y()) * (x - p.x());
      };
      for (int j = j0; j <= j1; ++j)
        for (int i = i0; i <= i1; ++i) {
          const double x = x0 + (i + 0.5) * h, y = y0 + (j + 0.5) * h;
          if (edge(a, b1, x, y) < 0 || edge(b1, c1, x, y) < 0 || edge(c1, a, x, y) < 0) continue;
          const float z = static_cast<float>(pa * x + pb * y + pc);
          const std::size_t k = static_cast<std::size_t>(j) * static_cast<std::size_t>(nx) +
                                static_cast<std::size_t>(i);
          if (z > zbuf[k]) {
            zbuf[k] = z;
            face[k] = fi;
          }
        }
    }
  }
  std::int32_t at(float x, float y) const {
    const int i = static_cast<int>((x - x0) * inv_h), j = static_cast<int>((y - y0) * inv_h);
    if (i < 0 || j < 0 || i >= nx || j >= ny) return -1;
    return face[static_cast<std::size_t>(j) * static_cast<std::size_t>(nx) +
                static_cast<std::size_t>(i)];
  }
};

struct Scan {
  geometry::TriangleMesh mesh;
  geometry::CameraIntrinsics k;
  sim::Trajectory path;
  std::int64_t frames = 0;
  double fps = 125;
};

inline std::uint32_t hash32(std::uint64_t x) {
  x ^= x >> 33;
  x *= 0xff51afd7ed558ccdull;
  x ^= x >> 33;
  x *= 0xc4ceb9fe1a85ec53ull;
  x ^= x >> 33;
  return static_cast<std::uint32_t>(x);
}

// Appends the measurements of frame `f` (per_frame pixels) to `out`.
void generate_frame(const Scan& s, const TopView& tv, std::int64_t f, int cols, int rows,
                    std::vector<mapping::Measurement>& out) {
  const auto t = std::chrono::nanoseconds(static_cast<std::int64_t>(f * 1e9 / s.fps));
  const geometry::Pose3 T = s.path.at(t);
  const Eigen::Matrix3f R = T.rotation().cast<float>();
  const Eigen::Vector3f c = T.translation().cast<float>();
  const Eigen::Vector3f axis = R.col(2);
  // Plane through the footprint centre.
  const float t_centre = 0.15f;
  const Eigen::Vector3f centre = c + t_centre * axis;
  const std::int32_t cf = tv.at(centre.x(), centre.y());
  const float zref =
      cf >= 0
          ? tv.plane[static_cast<std::size_t>(cf)].dot(Eigen::Vector3f(centre.x(), centre.y(), 1.f))
          : centre.z();
  const std::uint32_t hf = hash32(static_cast<std::uint64_t>(f));
  const float ox = (hf & 0xFFFF) / 65536.f, oy = (hf >> 16) / 65536.f;
  const float du = static_cast<float>(s.k.width) / static_cast<float>(cols);
  const float dv = static_cast<float>(s.k.height) / static_cast<float>(rows);
  const float ifx = static_cast<float>(1 / s.k.fx), ify = static_cast<float>(1 / s.k.fy);
  const float cx = static_cast<float>(s.k.cx), cy = static_cast<float>(s.k.cy);
  const auto& normals = s.mesh.face_normals();
  // Everything that depends only on the face within a frame (plane, normal, fibre, view
  // inclination) is looked up once per run of pixels on the same face (consecutive pixels
  // mostly share one), not per measurement.
  std::int32_t run_face = -1;
  float incl = 0, azimuth = 0;
  Eigen::Vector3f plane = Eigen::Vector3f::Zero(), normal = Eigen::Vector3f::UnitZ(),
                  direction = Eigen::Vector3f::UnitX();
  constexpr std::size_t kInclCache = 2048;
  std::array<std::int32_t, kInclCache> incl_face;
  std::array<float, kInclCache> incl_value{};
  incl_face.fill(-1);
  // The ray of pixel (u, v) is R (a(v) + u e), linear in u along a row.
  const Eigen::Vector3f ray_du = R.col(0) * (du * ifx);
  out.reserve(out.size() + static_cast<std::size_t>(rows) * static_cast<std::size_t>(cols));
  for (int r = 0; r < rows; ++r) {
    const float v = (r + oy) * dv - 0.5f;
    const float u0 = ox * du - 0.5f;
    const Eigen::Vector3f ray0 = R * Eigen::Vector3f((u0 - cx) * ifx, (v - cy) * ify, 1.f);
    for (int q = 0; q < cols; ++q) {
      const Eigen::Vector3f ray = ray0 + static_cast<float>(q) * ray_du;
      if (ray.z() > -1e-3f) continue;
      const float tt = (zref - c.z()) / ray.z();
      const float x = c.x() + tt * ray.x(), y = c.y() + tt * ray.y();
      const std::int32_t face = tv.at(x, y);
      if (face < 0) continue;
      if (face != run_face) {
        const auto fu = static_cast<std::size_t>(face);
        run_face = face;
        plane = tv.plane[fu];
        normal = normals[fu];
        direction = tv.direction[fu];
        azimuth = tv.azimuth[fu];
        // The view inclination of a face is the same all over the frame: cached by face.
        const std::size_t slot = fu & (kInclCache - 1);
        if (incl_face[slot] != face) {
          incl_face[slot] = face;
          incl_value[slot] = std::acos(std::clamp(-axis.dot(normal), -1.f, 1.f));
        }
        incl = incl_value[slot];
      }
      mapping::Measurement m;
      m.point = Eigen::Vector3f(x, y, plane.dot(Eigen::Vector3f(x, y, 1.f)));
      m.normal = normal;
      m.distance_m = (c - m.point).norm();
      m.inclination_rad = incl;
      m.direction = direction;
      m.azimuth_rad = azimuth;
      m.confidence =
          0.3f + 0.5f *
                     static_cast<float>(hash32(static_cast<std::uint64_t>(f) * 1000003u +
                                               static_cast<std::uint64_t>(r * cols + q)) >>
                                        8) /
                     16777216.f;
      m.triangle_id = face;
      m.time_ns = t.count();
      m.frame_id = static_cast<std::uint32_t>(f);
      out.push_back(m);
    }
  }
}

// CPU time of the whole process (all threads), s.
double process_cpu_s() {
  rusage ru{};
  getrusage(RUSAGE_SELF, &ru);
  return static_cast<double>(ru.ru_utime.tv_sec + ru.ru_stime.tv_sec) +
         1e-6 * static_cast<double>(ru.ru_utime.tv_usec + ru.ru_stime.tv_usec);
}

double peak_rss_mb() {
  rusage ru{};
  getrusage(RUSAGE_SELF, &ru);
  return static_cast<double>(ru.ru_maxrss) / 1024.0;  // KiB → MiB
}

}  // namespace

int run_fusion(int argc, char** argv) {
  CLI::App app{"cfrp-bench fusion: FusionMap insertions/s (1, 2 threads), bytes/voxel, stream"};
  std::string json_path;
  double stream_d = 1e8;
  double window_d = 4e6;
  int repeat = 3;
  double voxel_mm = 0.5;
  double density_d = 0;
  std::int64_t stream_batch = 262144;  // measurements per batch, both threads
  app.add_option("--json", json_path, "write results as JSON to FILE");
  app.add_option("--stream", stream_d,
                 "measurements in the streamed run (1e9 for acceptance; 0: skip)");
  app.add_option("--window", window_d, "measurements held in memory for the insert-rate runs");
  app.add_option("--repeat", repeat, "insert-rate repetitions (median)")
      ->check(CLI::PositiveNumber);
  app.add_option("--voxel-mm", voxel_mm, "voxel size (mm)");
  app.add_option("--density", density_d,
                 "measurements per full scan that set the pixel grid (default: --stream; e.g. "
                 "--stream 1e8 --density 1e9 runs the first tenth of the acceptance stream)");
  app.add_option("--batch", stream_batch, "stream: measurements generated per batch (both threads)")
      ->check(CLI::PositiveNumber);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  }
  const auto stream_n = static_cast<std::int64_t>(stream_d);
  const auto window_n = static_cast<std::int64_t>(window_d);
  if (stream_n < 0 || window_n < 1000) {
    std::fprintf(stderr, "cfrp-bench fusion: --stream must be ≥ 0 and --window ≥ 1000\n");
    return 2;
  }
  mapping::FusionMapConfig fc;
  fc.voxel_size_m = voxel_mm * 1e-3;
  if (!fc.validate().empty()) {
    std::fprintf(stderr, "cfrp-bench fusion: bad --voxel-mm\n");
    return 2;
  }

  const auto t_setup = Clock::now();
  Scan s;
  s.mesh = sim::make_complex_part();
  s.k.width = 800;
  s.k.height = 400;
  s.k.fx = s.k.fy = 1000;
  s.k.cx = 399.5;
  s.k.cy = 199.5;
  s.path = sim::plan_path(s.mesh, s.k, sim::ScanPathConfig{});
  s.frames = static_cast<std::int64_t>(geometry::to_seconds(s.path.duration()) * s.fps);
  const TopView tv(s.mesh);
  std::printf(
      "complex_part: %zu faces, %.3f m², scan %.1f s = %lld frames; top view %d × %d cells "
      "(setup %.1f s)\n",
      s.mesh.num_faces(), s.mesh.total_area(), geometry::to_seconds(s.path.duration()),
      static_cast<long long>(s.frames), tv.nx, tv.ny, seconds_since(t_setup));

  // Pixel grid per frame so that N measurements (about; pixels off the part are lost) span the
  // scan; 2:1 like the image.
  const auto grid_for = [&](std::int64_t n, int& cols, int& rows) {
    const double per_frame = std::max(1.0, static_cast<double>(n) / static_cast<double>(s.frames));
    rows = std::max(1, static_cast<int>(std::lround(std::sqrt(per_frame / 2))));
    cols = std::max(1, static_cast<int>(std::lround(per_frame / rows)));
  };
  constexpr int kThreads = 2;
  nlohmann::json doc = {{"cpu", cpu_name()}, {"voxel_mm", voxel_mm}};

  // --- streamed run -------------------------------------------------------------------------
  double bytes_per_voxel = 0;
  if (stream_n > 0) {
    int cols = 0, rows = 0;
    grid_for(density_d > 0 ? static_cast<std::int64_t>(density_d) : stream_n, cols, rows);
    mapping::FusionMap map(fc);
    std::vector<std::vector<mapping::Measurement>> bufs(kThreads);
    std::vector<mapping::Measurement> batch;
    // Batches small enough that the generated measurements are still in cache when inserted.
    const std::int64_t frames_per_batch = std::max<std::int64_t>(2, stream_batch / (cols * rows));
    std::int64_t generated = 0;
    // Repeat the scan (passes) until N measurements have been generated.
    std::int64_t f = 0, pass = 0;
    const double cpu0 = process_cpu_s();
    const auto t0 = Clock::now();
    double gen_s = 0;
    while (generated < stream_n) {
      const auto tg = Clock::now();
      const std::int64_t f_end = std::min(f + frames_per_batch, s.frames);
      std::vector<std::thread> workers;
      for (int t = 0; t < kThreads; ++t) {
        bufs[static_cast<std::size_t>(t)].clear();
        workers.emplace_back([&, t] {
          for (std::int64_t g = f + t; g < f_end; g += kThreads)
            generate_frame(s, tv, g + pass * s.frames, cols, rows,
                           bufs[static_cast<std::size_t>(t)]);
        });
      }
      for (auto& w : workers) w.join();
      gen_s += seconds_since(tg);
      for (auto& b : bufs) {
        const auto n =
            std::min<std::int64_t>(static_cast<std::int64_t>(b.size()), stream_n - generated);
        map.insert(std::span(b).first(static_cast<std::size_t>(n)), kThreads);
        generated += n;
      }
      f = f_end;
      if (f >= s.frames) {
        f = 0;
        ++pass;
      }
    }
    const double secs = seconds_since(t0);
    const double cpu_s = process_cpu_s() - cpu0;
    const double rss = peak_rss_mb();
    bytes_per_voxel =
        static_cast<double>(map.memory_bytes()) / static_cast<double>(map.num_voxels());
    const auto& c = map.counters();
    std::printf(
        "stream: %lld measurements (%d × %d px per frame, %lld passes) in %.2f s "
        "(%.2f s generating, both threads; %.1f s CPU), %.1f M/s; peak RSS %.0f MiB; %zu voxels in "
        "%zu "
        "bricks, %.1f bytes/voxel; accepted %llu, rejected incl %llu dist %llu invalid %llu\n",
        static_cast<long long>(generated), cols, rows, static_cast<long long>(pass + (f > 0)), secs,
        gen_s, cpu_s, generated / secs * 1e-6, rss, map.num_voxels(), map.num_bricks(),
        bytes_per_voxel, static_cast<unsigned long long>(c.accepted),
        static_cast<unsigned long long>(c.rejected_inclination),
        static_cast<unsigned long long>(c.rejected_distance),
        static_cast<unsigned long long>(c.rejected_invalid));
    const std::string key = stream_n == 1000000000 ? "stream_1e9" : "stream";
    doc[key] = {{"measurements", generated},
                {"seconds", secs},
                {"generate_seconds", gen_s},
                {"cpu_seconds", cpu_s},
                {"peak_rss_mb", rss},
                {"voxels", map.num_voxels()},
                {"bricks", map.num_bricks()},
                {"threads", kThreads},
                {"accepted", c.accepted},
                {"rejected_inclination", c.rejected_inclination},
                {"rejected_distance", c.rejected_distance}};
  }

  // --- insert rate on a window held in memory -------------------------------------------------
  {
    int cols = 0, rows = 0;
    grid_for(stream_n > 0 ? stream_n : 1000000000, cols, rows);
    std::vector<mapping::Measurement> window;
    window.reserve(static_cast<std::size_t>(window_n + 2 * cols * rows));
    for (std::int64_t f = s.frames / 2; static_cast<std::int64_t>(window.size()) < window_n; ++f)
      generate_frame(s, tv, f, cols, rows, window);
    window.resize(static_cast<std::size_t>(window_n));
    double rate[3] = {0, 0, 0}, cpu_rate[3] = {0, 0, 0};
    std::size_t voxels = 0;
    std::uint64_t replaced = 0, accepted = 0;
    for (int threads : {1, 2}) {
      std::vector<double> times, cpu;
      for (int r = 0; r < repeat; ++r) {
        mapping::FusionMap map(fc);
        const double c0 = process_cpu_s();
        const auto t0 = Clock::now();
        map.insert(window, threads);
        times.push_back(seconds_since(t0));
        cpu.push_back((process_cpu_s() - c0) / threads);
        voxels = map.num_voxels();
        replaced = map.counters().best_replaced;
        accepted = map.counters().accepted;
        if (stream_n == 0) bytes_per_voxel = static_cast<double>(map.memory_bytes()) / voxels;
      }
      std::sort(times.begin(), times.end());
      std::sort(cpu.begin(), cpu.end());
      rate[threads] = static_cast<double>(window_n) / times[times.size() / 2];
      cpu_rate[threads] = static_cast<double>(window_n) / cpu[cpu.size() / 2];
      // On a loaded machine the wall time includes time the threads waited for a core; the CPU
      // time per thread (process CPU / threads) is what an idle machine would show.
      std::printf(
          "insert %d thread%s: %.1f M/s wall (median of %d; min %.3f s, max %.3f s), "
          "%.1f M/s by CPU time (window / (CPU s / threads)); %zu voxels, %llu accepted, "
          "%llu replaced\n",
          threads, threads > 1 ? "s" : "", rate[threads] * 1e-6, repeat, times.front(),
          times.back(), cpu_rate[threads] * 1e-6, voxels, static_cast<unsigned long long>(accepted),
          static_cast<unsigned long long>(replaced));
    }
    std::printf("scaling 2/1 threads: %.2f× wall, %.2f× by CPU time\n", rate[2] / rate[1],
                cpu_rate[2] / cpu_rate[1]);
    doc["inserts_per_s_1t"] = rate[1];
    doc["inserts_per_s_2t"] = rate[2];
    doc["cpu_time_inserts_per_s_1t"] = cpu_rate[1];
    doc["cpu_time_inserts_per_s_2t"] = cpu_rate[2];
    doc["window"] = {{"measurements", window_n}, {"voxels", voxels}, {"repeat", repeat}};
  }
  doc["bytes_per_voxel"] = bytes_per_voxel;
  if (!json_path.empty()) {
    std::ofstream out(json_path);
    if (!out) {
      std::fprintf(stderr, "cfrp-bench fusion: cannot write %s\n", json_path.c_str());
      return 1;
    }
    out << doc.dump(2) << "\n";
  }
  return 0;
}

}  // namespace cfrp::bench
