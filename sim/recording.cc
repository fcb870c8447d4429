#include "sim/recording.h"

#include <zlib.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iomanip>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <random>
#include <stdexcept>

namespace cfrp::sim {

namespace fs = std::filesystem;
using geometry::Pose3;
using nlohmann::json;

Pose3 CellConfig::default_T_base_part() {
  Pose3 T = Pose3::Identity();
  T.linear() = Eigen::AngleAxisd(geometry::deg_to_rad(90.0), Eigen::Vector3d::UnitZ()).toRotationMatrix();
  T.translation() = Eigen::Vector3d(1.1, 0.0, 0.35);
  return T;
}

Pose3 CellConfig::default_T_flange_camera() {
  Pose3 T = Pose3::Identity();
  T.linear() = Eigen::AngleAxisd(geometry::deg_to_rad(-90.0), Eigen::Vector3d::UnitZ()).toRotationMatrix();
  T.translation() = Eigen::Vector3d(0.0, 0.045, 0.11);
  return T;
}

namespace {

json pose_json(const Pose3& T) {
  const auto v = geometry::to_xyz_wxyz(T);
  return json{{"xyz_m", {v[0], v[1], v[2]}}, {"q_wxyz", {v[3], v[4], v[5], v[6]}}};
}

void write_json(const fs::path& path, const json& j) {
  std::ofstream out(path);
  if (!out) throw std::runtime_error("cannot write " + path.string());
  out << std::setw(2) << j << "\n";
  if (!out) throw std::runtime_error("error writing " + path.string());
}

std::string pose_csv(const Pose3& T) {
  const auto v = geometry::to_xyz_wxyz(T);
  char buf[256];
  std::snprintf(buf, sizeof buf, "%.9f,%.9f,%.9f,%.12f,%.12f,%.12f,%.12f", v[0], v[1], v[2], v[3],
                v[4], v[5], v[6]);
  return buf;
}

void write_truth(const fs::path& path, const FrameTruth& t) {
  gzFile f = gzopen(path.string().c_str(), "wb1");
  if (!f) throw std::runtime_error("cannot write " + path.string());
  const char magic[8] = {'C', 'F', 'R', 'P', 'G', 'T', '1', '\0'};
  const std::uint32_t dims[2] = {static_cast<std::uint32_t>(t.width),
                                 static_cast<std::uint32_t>(t.height)};
  bool ok = gzwrite(f, magic, sizeof magic) == sizeof magic;
  ok = ok && gzwrite(f, dims, sizeof dims) == sizeof dims;
  auto put = [&](const void* data, std::size_t bytes) {
    ok = ok && gzwrite(f, data, static_cast<unsigned>(bytes)) == static_cast<int>(bytes);
  };
  const std::size_t n = t.face.size();
  put(t.face.data(), n * sizeof(std::int32_t));
  put(t.point.data(), n * sizeof(Eigen::Vector3f));
  put(t.normal.data(), n * sizeof(Eigen::Vector3f));
  put(t.fibre.data(), n * sizeof(Eigen::Vector3f));
  put(t.coverage.data(), n * sizeof(float));
  if (gzclose(f) != Z_OK || !ok) throw std::runtime_error("error writing " + path.string());
}

}  // namespace

Pose3 perturb_pose(const Pose3& T, std::mt19937_64& rng, double sigma_m, double sigma_rad) {
  std::normal_distribution<double> g(0.0, 1.0);
  Pose3 out = T;
  out.translation() += sigma_m * Eigen::Vector3d(g(rng), g(rng), g(rng));
  const Eigen::Vector3d w = sigma_rad * Eigen::Vector3d(g(rng), g(rng), g(rng));
  if (w.norm() > 0) {
    out.linear() = Eigen::AngleAxisd(w.norm(), w.normalized()).toRotationMatrix() * T.linear();
  }
  return out;
}

RecordingSummary record_scan(const RecordingRequest& r, const fs::path& out,
                             const std::function<void(int, int)>& progress) {
  if (!r.mesh || !r.field) throw std::invalid_argument("record_scan: mesh and field are required");
  if (r.frames < 1) throw std::invalid_argument("record_scan: frames must be >= 1");
  if (r.truth_stride < 0) throw std::invalid_argument("record_scan: truth stride must be >= 0");
  if (!(r.cell.robot_rate_hz > 0)) throw std::invalid_argument("record_scan: robot rate must be > 0");
  SensorConfig sensor_config = r.sensor;
  sensor_config.seed = r.seed;
  const Sensor sensor = make_sensor(sensor_config);
  const Trajectory traj = plan_path(*r.mesh, sensor.nominal.camera, r.path);
  const double path_s = geometry::to_seconds(traj.duration());
  const double frame_dt = 1.0 / sensor.nominal.fps_hz;
  const double scan_s = (r.frames - 1) * frame_dt + sensor.nominal.exposure_s;
  if (r.start_s < 0 || r.start_s + scan_s > path_s + 1e-9) {
    char buf[200];
    std::snprintf(buf, sizeof buf,
                  "record_scan: %d frames at %.1f fps from t = %.3f s need %.3f s of path, the "
                  "path lasts %.3f s",
                  r.frames, sensor.nominal.fps_hz, r.start_s, scan_s, path_s);
    throw std::invalid_argument(buf);
  }

  std::error_code ec;
  fs::create_directories(out / "frames", ec);
  fs::create_directories(out / "truth", ec);
  if (ec) throw std::runtime_error("cannot create " + out.string() + ": " + ec.message());

  geometry::write_ply(*r.mesh, out / "part.ply", 1e-3);
  write_sensor_nominal(sensor.nominal, out / "sensor.toml");
  write_json(out / "calibration.json",
             json{{"T_base_part", pose_json(r.cell.T_base_part)},
                  {"T_flange_camera", pose_json(r.cell.T_flange_camera)},
                  {"note", "transforms as the cell's calibration gives them; units m, quaternion "
                           "Hamilton (w, x, y, z)"}});

  const RayCaster caster(*r.mesh);
  const Renderer renderer(caster, *r.field, sensor);
  RenderOptions opts;
  opts.threads = r.threads;

  std::ofstream frames_csv(out / "frames.csv");
  frames_csv << "frame_id,led,camera_exposure_start_ns,exposure_ns,file\n";
  json truth_frames = json::array();

  RecordingSummary sum;
  sum.path_seconds = path_s;
  sum.scan_seconds = scan_s;
  cv::Mat image;
  FrameTruth truth;
  const auto t_begin = std::chrono::steady_clock::now();
  double dn_sum = 0;
  double hit_sum = 0;
  const int n_leds = sensor.nominal.ring.count;
  for (int k = 0; k < r.frames; ++k) {
    const double t_start = r.start_s + k * frame_dt;
    const double t_mid = t_start + 0.5 * sensor.nominal.exposure_s;
    const Pose3 T_part_camera = traj.at(geometry::from_seconds(t_mid));
    const int led = k % n_leds;
    const bool want_truth = r.truth_stride > 0 && k % r.truth_stride == 0;
    opts.want_truth = want_truth;
    renderer.render(T_part_camera, led, static_cast<std::uint64_t>(k), opts, image,
                    want_truth ? &truth : nullptr);
    char name[32];
    std::snprintf(name, sizeof name, "%06d.png", k);
    const fs::path png = out / "frames" / name;
    if (!cv::imwrite(png.string(), image)) throw std::runtime_error("cannot write " + png.string());
    double mn, mx;
    cv::minMaxLoc(image, &mn, &mx);
    sum.max_dn = std::max(sum.max_dn, mx);
    dn_sum += cv::mean(image)[0];
    const auto cam_ns = static_cast<std::int64_t>(std::llround((t_start + r.cell.camera_offset_s) * 1e9));
    frames_csv << k << "," << led << "," << cam_ns << ","
               << std::llround(sensor.nominal.exposure_s * 1e9) << ",frames/" << name << "\n";
    const Pose3 T_base_flange =
        r.cell.T_base_part * T_part_camera * r.cell.T_flange_camera.inverse();
    json tf{{"frame_id", k}, {"led", led}, {"t_mid_s", t_mid},
            {"T_part_camera", pose_json(T_part_camera)}, {"T_base_flange", pose_json(T_base_flange)}};
    if (want_truth) {
      char tname[32];
      std::snprintf(tname, sizeof tname, "%06d.bin.gz", k);
      write_truth(out / "truth" / tname, truth);
      tf["truth_file"] = std::string("truth/") + tname;
      std::size_t hits = 0;
      for (auto f : truth.face) hits += f >= 0;
      hit_sum += static_cast<double>(hits) / static_cast<double>(truth.face.size());
      ++sum.truth_frames;
    }
    truth_frames.push_back(tf);
    ++sum.frames;
    if (progress) progress(k + 1, r.frames);
  }
  sum.render_seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t_begin).count();
  sum.mean_dn = dn_sum / sum.frames;
  sum.hit_fraction = sum.truth_frames ? hit_sum / sum.truth_frames : 0.0;
  if (!frames_csv) throw std::runtime_error("error writing " + (out / "frames.csv").string());

  // Robot stream over the recorded span plus lead-in and lead-out.
  std::mt19937_64 rng(r.seed * 7919 + 3);
  std::ofstream poses_csv(out / "poses.csv");
  poses_csv << "seq,controller_ns,x_m,y_m,z_m,qw,qx,qy,qz\n";
  const double pose_dt = 1.0 / r.cell.robot_rate_hz;
  const double t0 = std::max(0.0, r.start_s - r.cell.lead_in_s);
  const double t1 = std::min(path_s, r.start_s + scan_s + r.cell.lead_in_s);
  std::uint32_t seq = 1;
  for (double t = t0; t <= t1 + 1e-12; t += pose_dt, ++seq) {
    const Pose3 T_base_flange = r.cell.T_base_part * traj.at(geometry::from_seconds(t)) *
                                r.cell.T_flange_camera.inverse();
    const Pose3 reported = perturb_pose(T_base_flange, rng, r.cell.pose_noise_m,
                                   geometry::deg_to_rad(r.cell.pose_noise_deg));
    poses_csv << seq << "," << std::llround((t + r.cell.controller_offset_s) * 1e9) << ","
              << pose_csv(reported) << "\n";
    ++sum.poses;
  }
  if (!poses_csv) throw std::runtime_error("error writing " + (out / "poses.csv").string());

  const auto& k = sensor.nominal.camera;
  write_json(out / "recording.json",
             json{{"format", "cfrp-recording"},
                  {"version", 1},
                  {"part", r.part_label},
                  {"part_file", "part.ply"},
                  {"part_file_unit_m", 1e-3},
                  {"faces", r.mesh->num_faces()},
                  {"field", r.field_label},
                  {"frames", sum.frames},
                  {"fps_hz", sensor.nominal.fps_hz},
                  {"exposure_s", sensor.nominal.exposure_s},
                  {"width_px", k.width},
                  {"height_px", k.height},
                  {"bit_depth", sensor.nominal.bit_depth},
                  {"leds", n_leds},
                  {"led_of_frame", "frame_id mod leds"},
                  {"robot_rate_hz", r.cell.robot_rate_hz},
                  {"poses", sum.poses},
                  {"speed_mps", r.path.speed_mps},
                  {"standoff_m", r.path.standoff_m},
                  {"seed", r.seed},
                  {"clocks", {{"camera", "ns, device clock"}, {"controller", "ns, controller clock"}}}});

  const SensorTruth& st = sensor.truth;
  json leds = json::array();
  for (std::size_t i = 0; i < st.led_gains.size(); ++i) {
    const auto& p = st.led_positions_camera[i];
    leds.push_back({{"position_camera_m", {p.x(), p.y(), p.z()}}, {"gain", st.led_gains[i]}});
  }
  write_json(out / "truth" / "truth.json",
             json{{"hidden", "ground truth: evaluation code only"},
                  {"leds", leds},
                  {"lobe_sigma_rad", st.lobe_sigma_rad},
                  {"kd_over_ks", st.kd_over_ks},
                  {"resin_albedo", st.resin_albedo},
                  {"ambient_fraction", st.ambient_fraction},
                  {"full_well_e", st.full_well_e},
                  {"read_noise_e", st.read_noise_e},
                  {"pose_noise_m", r.cell.pose_noise_m},
                  {"pose_noise_deg", r.cell.pose_noise_deg},
                  {"controller_offset_s", r.cell.controller_offset_s},
                  {"camera_offset_s", r.cell.camera_offset_s},
                  {"T_base_part", pose_json(r.cell.T_base_part)},
                  {"T_flange_camera", pose_json(r.cell.T_flange_camera)},
                  {"truth_format", "CFRPGT1: magic[8], u32 width, u32 height, i32 face[n], "
                                   "f32 point[3n], f32 normal[3n], f32 fibre[3n], f32 coverage[n] "
                                   "(little endian, gzip)"},
                  {"frames", truth_frames}});
  return sum;
}

}  // namespace cfrp::sim
