#include "daemon/thermo_station.h"

#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <deque>
#include <mutex>
#include <stdexcept>
#include <thread>

#include "config/pose_keys.h"
#include "config/table.h"
#include "mapping/surface_projector.h"
#include "thermo/defect_report.h"

namespace cfrp::daemon {
namespace {

using config::Range;
using Clock = std::chrono::steady_clock;

std::string format_mm2(double mm2) {
  char b[32];
  std::snprintf(b, sizeof b, "%.1f", mm2);
  return b;
}

}  // namespace

drivers::CameraConfig default_ir_camera_config() {
  drivers::CameraConfig c;
  c.width = 640;
  c.height = 512;
  c.format = drivers::PixelFormat::kMono16;
  c.frame_rate_hz = 60;
  return c;
}

void read_thermo_config(const config::Table& t, ThermoModeConfig& c) {
  ThermoScanConfig& s = c.scan;
  t.get("frames", s.ppt.num_frames, Range::between(8, 1 << 20));
  t.get("frequencies_hz", s.ppt.frequencies_hz, Range::above(0));
  t.get_enum("ppt_method", s.ppt.method,
             {{"direct", thermo::PptMethod::kDirect}, {"goertzel", thermo::PptMethod::kGoertzel}});
  t.get("ppt_threads", s.ppt.threads, Range::between(1, 64));
  double flash_ms = s.flash_duration_s * 1e3;
  t.get("flash_ms", flash_ms, Range::between(0.01, 999));
  s.flash_duration_s = flash_ms * 1e-3;
  t.get("flash_min_rise_counts", s.flash_min_rise_counts, Range::above(0));
  t.get("max_frames_before_flash", s.max_frames_before_flash, Range::between(1, 1 << 20));
  t.get("frame_timeout_s", s.frame_timeout_s, Range::between(0.001, 60));
  t.get("projector", s.projector);
  t.check(s.projector == "raster" || s.projector == "embree", "projector",
          "must be \"raster\" or \"embree\"");

  // The IR camera's frames and model.
  s.width = c.camera.width;
  s.height = c.camera.height;
  s.ppt.frame_period_s = 1.0 / c.camera.frame_rate_hz;
  t.check(c.camera.format == drivers::PixelFormat::kMono16 ||
              c.camera.format == drivers::PixelFormat::kMono12,
          "camera", "the IR camera must stream Mono16 or Mono12 (pixel_format)");
  const config::Table k = t.table("intrinsics");
  k.require("fx_px");
  k.require("fy_px");
  c.intrinsics.width = c.camera.width;
  c.intrinsics.height = c.camera.height;
  c.intrinsics.cx = 0.5 * (c.camera.width - 1);
  c.intrinsics.cy = 0.5 * (c.camera.height - 1);
  k.get("fx_px", c.intrinsics.fx, Range::above(0));
  k.get("fy_px", c.intrinsics.fy, Range::above(0));
  k.get("cx_px", c.intrinsics.cx);
  k.get("cy_px", c.intrinsics.cy);
  if (c.intrinsics.fx > 0 && c.intrinsics.fy > 0) {
    try {
      geometry::PinholeCamera check(c.intrinsics);
    } catch (const std::exception& e) {
      k.report("", e.what());
    }
  }

  const config::Table p = t.table("phase");
  p.get("level", s.phase.level, Range::between(0, 255));
  p.get("gain_levels_per_rad", s.phase.gain_levels_per_rad, Range::above(0));
  p.get("invert", s.phase.invert);
  const config::Table g = t.table("segmentation");
  g.get_enum("method", s.segmentation.method,
             {{"unsharp-mask", thermo::GlueThresholdMethod::kUnsharpMask},
              {"otsu", thermo::GlueThresholdMethod::kOtsu}});
  g.get("median_aperture_px", s.segmentation.median_aperture_px, Range::between(1, 255));
  g.get("usm_kernel_px", s.segmentation.usm_kernel_px, Range::between(1, 1023));
  g.get("usm_amount", s.segmentation.usm_amount, Range::at_least(0));
  g.get("usm_threshold", s.segmentation.usm_threshold, Range::at_least(0));
  g.get("glue_threshold", s.segmentation.glue_threshold, Range::between(0, 255));
  g.get("min_contour_area_px", s.segmentation.min_contour_area_px, Range::at_least(0));
  g.get("blur_decimation", s.segmentation.blur_decimation, Range::between(1, 8));
  const config::Table q = t.table("comparison");
  q.get("soft_blur_px", s.comparison.soft_blur_px, Range::between(1, 1023));
  q.get("diff_threshold", s.comparison.diff_threshold, Range::between(0, 255));
  q.get("min_region_px", s.comparison.min_region_px, Range::at_least(1));
  q.get("sign_test", s.comparison.sign_test);
  q.get("heat_test", s.comparison.heat_test);
  q.get_enum("method", s.method,
             {{"gated", thermo::ComparisonMethod::kGated},
              {"phase", thermo::ComparisonMethod::kPhase}});
  const config::Table gt = t.table("gates");
  gt.get("first_s", s.gates.first_s, Range::above(0));
  gt.get("ratio", s.gates.ratio, Range::above(1));
  gt.get("count", s.gates.count, Range::between(1, 64));
  const config::Table gd = t.table("gated");
  gd.get("smoothing_px", s.gated.smoothing_px, Range::at_least(0));
  gd.get("detect_snr", s.gated.detect_snr, Range::above(0));
  gd.get("detect_contrast", s.gated.detect_contrast, Range::at_least(0));
  gd.get("size_onset", s.gated.size_onset, Range::between(0, 1));
  gd.get("size_fraction", s.gated.size_fraction, Range::between(0, 1));
  gd.get("local_px", s.gated.local_px, Range::between(0, 1000));
  gd.get("local_floor", s.gated.local_floor, Range::between(0, 1));
  gd.get("min_region_px", s.gated.min_region_px, Range::at_least(1));
  gd.get("work_scale", s.gated.work_scale, Range::between(1, 4));
  gd.get("bead_relative", s.gated.bead_relative);
  gd.get("fit_missing_ends", s.gated.fit_missing_ends);
  gd.get("fit_a_bands", s.gated.fit_a_bands);

  if (t.has("T_flange_camera")) {
    geometry::Pose3 T = geometry::Pose3::Identity();
    config::read_pose(t.table("T_flange_camera"), T);
    c.T_flange_camera = T;
  }
  t.get("max_pose_age_s", c.max_pose_age_s, Range::between(0.001, 60));
  for (const config::Table& v : t.tables("viewpoint")) {
    v.require("index");
    v.require("T_part_camera");
    std::uint32_t index = 0;
    v.get("index", index, Range::between(0, 1e6));
    geometry::Pose3 T = geometry::Pose3::Identity();
    config::read_pose(v.table("T_part_camera"), T);
    v.check(!c.viewpoints.count(index), "index", "duplicate viewpoint index");
    c.viewpoints[index] = T;
  }
  for (const std::string& e : s.validate()) t.report("", e);
}

namespace {

struct StationCommand {
  enum Kind { kStart, kInPosition, kStop } kind = kStart;
  std::string part, part_type;
  bool reference = false;
  std::shared_ptr<const geometry::TriangleMesh> mesh;
  store::ScanInfo info;
  std::uint32_t viewpoint = 0;
  std::optional<geometry::Pose3> T_part_camera;  // kInPosition: from the robot
};

StationCommand stop_command() {
  StationCommand c;
  c.kind = StationCommand::kStop;
  return c;
}

}  // namespace

struct ThermoStation::Impl {
  ThermoModeConfig config;
  std::unique_ptr<drivers::Camera> camera;
  std::unique_ptr<drivers::IlluminationController> flash;
  Publisher* publisher = nullptr;
  store::ScanStore* store = nullptr;
  LogFn log;
  geometry::PinholeCamera ir_camera;

  mutable std::mutex mu;
  std::condition_variable cv, done_cv;
  std::deque<StationCommand> queue;
  bool executing = false, quit = false;
  bool open = false;  // control side: a scan started and not yet stopped
  ThermoStationStatus st;

  // Station thread only.
  std::unique_ptr<ThermoScanRunner> runner;
  std::shared_ptr<const geometry::TriangleMesh> mesh;
  bool reference = false;
  std::string part_type, part_name, scan_name;
  int reference_views = 0;
  std::map<std::uint32_t, std::vector<thermo::ReportedDefect>> report;  // last accepted per view
  std::map<std::string, std::uint64_t> rejected_before;                 // of earlier runners
  std::uint64_t defects_before = 0, publish_failures_before = 0;
  bool camera_started = false;
  std::string camera_error;
  std::thread thread;

  Impl(const ThermoModeConfig& c, std::unique_ptr<drivers::Camera> cam,
       std::unique_ptr<drivers::IlluminationController> fl, Publisher& pub, store::ScanStore& sto,
       LogFn lg)
      : config(c),
        camera(std::move(cam)),
        flash(std::move(fl)),
        publisher(&pub),
        store(&sto),
        log(std::move(lg)),
        ir_camera(c.intrinsics) {}

  void say(bool error, std::string message) {
    if (log) log(error, message);
    std::lock_guard lock(mu);
    st.message = std::move(message);
    ++st.events;
  }

  void update_counters() {
    std::lock_guard lock(mu);
    st.rejected = rejected_before;
    st.defects = defects_before;
    st.publish_failures = publish_failures_before;
    if (runner) {
      for (const auto& [k, v] : runner->rejections()) st.rejected[k] += v;
      st.defects += runner->defects_published();
      st.publish_failures += runner->publish_failures();
    }
    st.camera_connected = camera_started && camera->stats().connected;
    st.camera_error = camera_error;
  }

  bool ensure_camera() {
    if (camera_started) return true;
    try {
      camera->start();
      camera_started = true;
      camera_error.clear();
    } catch (const std::exception& e) {
      if (camera_error != e.what() && log) log(true, std::string("IR camera: ") + e.what());
      camera_error = e.what();
    }
    update_counters();
    return camera_started;
  }

  void run() {
    auto backoff = std::chrono::milliseconds(100);
    auto next_try = Clock::now();
    std::unique_lock lock(mu);
    while (true) {
      if (queue.empty() && !quit) {
        cv.wait_for(lock, std::chrono::milliseconds(100));
      }
      if (queue.empty()) {
        if (quit) break;
        if (!camera_started && Clock::now() >= next_try) {
          lock.unlock();
          const bool ok = ensure_camera();
          lock.lock();
          if (!ok) {
            next_try = Clock::now() + backoff;
            backoff = std::min(backoff * 2, std::chrono::milliseconds(2000));
          }
        }
        continue;
      }
      StationCommand c = std::move(queue.front());
      queue.pop_front();
      executing = true;
      lock.unlock();
      execute(c);
      lock.lock();
      executing = false;
      done_cv.notify_all();
    }
  }

  void execute(const StationCommand& c) {
    switch (c.kind) {
      case StationCommand::kStart:
        do_start(c);
        break;
      case StationCommand::kInPosition:
        do_view(c.viewpoint, c.T_part_camera);
        break;
      case StationCommand::kStop:
        do_stop();
        break;
    }
    update_counters();
  }

  void do_start(const StationCommand& c) {
    try {
      mesh = c.mesh;
      runner = std::make_unique<ThermoScanRunner>(config.scan, *camera, *flash, *mesh, ir_camera,
                                                  *publisher, *store);
      reference = c.reference;
      part_type = c.part_type;
      part_name = c.part;
      reference_views = 0;
      report.clear();
      if (reference) {
        scan_name = "thermo-reference:" + part_type;
      } else {
        const std::int64_t id = runner->begin("", part_type, c.info);
        scan_name = "scan-" + std::to_string(id);
      }
      {
        std::lock_guard lock(mu);
        st.active = true;
        st.reference = reference;
        st.scan_id = scan_name;
        st.part = c.part;
      }
      say(false, reference ? "thermography: recording the reference library of '" + part_type +
                                 "' from part " + c.part
                           : "thermography scan " + scan_name + " of part " + c.part +
                                 " (part type '" + part_type + "')");
    } catch (const std::exception& e) {
      runner.reset();
      {
        std::lock_guard lock(mu);
        open = false;
        st.active = false;
      }
      say(true, "thermography scan of part " + c.part + " not started: " + e.what());
    }
  }

  // The end of a viewpoint's processing, whatever its outcome (the PLC handshake waits for it).
  void view_completed(bool accepted, std::size_t defects, double mm2) {
    std::lock_guard lock(mu);
    ++st.views_completed;
    st.last_view_accepted = accepted;
    st.last_view_defects = static_cast<std::uint32_t>(defects);
    st.last_view_area_mm2 = mm2;
  }

  void do_view(std::uint32_t vp, const std::optional<geometry::Pose3>& from_robot) {
    bool accepted = false;
    std::size_t defects = 0;
    double area_mm2 = 0;
    struct Completion {
      Impl* self;
      bool& accepted;
      std::size_t& defects;
      double& mm2;
      ~Completion() { self->view_completed(accepted, defects, mm2); }
    } completion{this, accepted, defects, area_mm2};
    if (!runner) {
      say(true, "thermography viewpoint " + std::to_string(vp) + ": no scan open");
      return;
    }
    std::uint64_t sequence = 0;
    {
      std::lock_guard lock(mu);
      sequence = ++st.sequences;
    }
    const std::string who = scan_name + " viewpoint " + std::to_string(vp) + " (sequence " +
                            std::to_string(sequence) + ")";
    if (!ensure_camera()) {
      ++rejected_before["camera_unavailable"];
      say(true, who + " rejected (camera_unavailable): IR camera not open: " + camera_error);
      return;
    }
    // The IR camera pose: the robot's (given), else the configured viewpoint's.
    std::optional<geometry::Pose3> pose = from_robot;
    if (!pose) {
      const auto it = config.viewpoints.find(vp);
      if (it != config.viewpoints.end()) pose = it->second;
    }
    ThermoViewResult r;
    if (reference) {
      if (!pose) {
        ++rejected_before["no_pose"];
        say(true, who + " rejected (no_pose): no [[thermo.viewpoint]] with index " +
                      std::to_string(vp) + " (a reference view is stored with its pose)");
        return;
      }
      r = runner->record_reference(vp, *pose);
    } else {
      r = runner->in_position(vp, pose);
    }
    if (!r.accepted()) {
      say(true, who + " rejected (" + to_string(r.reject) + "): " + r.reason);
      return;
    }
    {
      std::lock_guard lock(mu);
      ++st.accepted;
    }
    accepted = true;
    if (reference) {
      ++reference_views;
      say(false, who + ": reference recorded (" + std::to_string(r.frames_recorded) + " frames)");
      return;
    }
    double mm2 = 0;
    auto& listed = report[vp];
    listed.clear();
    for (std::size_t i = 0; i < r.regions.size(); ++i) {
      mm2 += r.regions[i].area_m2 * 1e6;
      listed.push_back({vp, static_cast<int>(i), r.kinds[i], r.regions[i]});
    }
    defects = r.regions.size();
    area_mm2 = mm2;
    say(false, who + ": accepted, " + std::to_string(r.regions.size()) + " defect(s), " +
                   format_mm2(mm2) + " mm² (" + std::to_string(r.frames_recorded) + " frames)");
  }

  void do_stop() {
    if (!runner) {
      say(true, "thermography stop: no scan open");
      return;
    }
    std::string message;
    bool error = false;
    try {
      if (reference) {
        if (reference_views == 0) {
          error = true;
          message = "reference recording of '" + part_type +
                    "' ended without an accepted view: the library is unchanged";
        } else {
          const std::int64_t id = runner->save_references(part_type);
          message = "reference library of '" + part_type +
                    "' saved: " + std::to_string(reference_views) + " view(s) (store scan " +
                    std::to_string(id) + ")";
        }
      } else {
        message = scan_name + " done: " + runner->finish();
        if (!config.report_dir.empty()) {
          std::vector<thermo::ReportedDefect> all;
          for (const auto& [vp, list] : report) all.insert(all.end(), list.begin(), list.end());
          const std::filesystem::path dir = config.report_dir / scan_name;
          try {
            auto projector = mapping::make_surface_projector(config.scan.projector, *mesh);
            thermo::write_defect_report(dir, scan_name, part_name, *mesh, *projector, all);
            message += "; report " + dir.string();
          } catch (const std::exception& e) {
            error = true;
            message += "; report not written: " + std::string(e.what());
          }
        }
      }
    } catch (const std::exception& e) {
      error = true;
      message = scan_name + ": closing failed: " + e.what();
    }
    for (const auto& [k, v] : runner->rejections()) rejected_before[k] += v;
    defects_before += runner->defects_published();
    publish_failures_before += runner->publish_failures();
    runner.reset();
    mesh.reset();
    {
      std::lock_guard lock(mu);
      open = false;
      st.active = false;
    }
    say(error, message);
  }

  void push(StationCommand c) {
    queue.push_back(std::move(c));
    cv.notify_all();
  }
};

ThermoStation::ThermoStation(const ThermoModeConfig& config,
                             std::unique_ptr<drivers::Camera> camera,
                             std::unique_ptr<drivers::IlluminationController> flash,
                             Publisher& publisher, store::ScanStore& store, LogFn log) {
  const auto errors = config.scan.validate();
  if (!errors.empty()) {
    std::string msg = "thermography config:";
    for (const auto& e : errors) msg += " " + e + ";";
    throw std::invalid_argument(msg);
  }
  if (!camera || !flash) throw std::invalid_argument("ThermoStation: camera and flash required");
  impl_ = std::make_unique<Impl>(config, std::move(camera), std::move(flash), publisher, store,
                                 std::move(log));
  impl_->thread = std::thread([m = impl_.get()] { m->run(); });
}

ThermoStation::~ThermoStation() {
  Impl& m = *impl_;
  {
    std::lock_guard lock(m.mu);
    if (m.open) {
      m.push(stop_command());
      m.open = false;
    }
    m.quit = true;
    m.cv.notify_all();
  }
  m.thread.join();
  if (m.camera_started) m.camera->stop();
}

bool ThermoStation::active() const {
  std::lock_guard lock(impl_->mu);
  return impl_->open || impl_->st.active;
}

bool ThermoStation::start(const std::string& part_name, const std::string& part_type,
                          bool reference, std::shared_ptr<const geometry::TriangleMesh> mesh,
                          const store::ScanInfo& info, std::string* why) {
  Impl& m = *impl_;
  std::lock_guard lock(m.mu);
  if (m.open || m.st.active) {
    if (why) *why = "thermography scan " + m.st.scan_id + " is still open";
    return false;
  }
  if (!mesh) {
    if (why) *why = "no mesh";
    return false;
  }
  StationCommand c;
  c.kind = StationCommand::kStart;
  c.part = part_name;
  c.part_type = part_type;
  c.reference = reference;
  c.mesh = std::move(mesh);
  c.info = info;
  m.open = true;
  m.push(std::move(c));
  return true;
}

bool ThermoStation::in_position(std::uint32_t viewpoint,
                                std::optional<geometry::Pose3> T_part_camera) {
  Impl& m = *impl_;
  std::lock_guard lock(m.mu);
  if (!m.open) return false;
  StationCommand c;
  c.kind = StationCommand::kInPosition;
  c.viewpoint = viewpoint;
  c.T_part_camera = T_part_camera;
  m.push(std::move(c));
  return true;
}

bool ThermoStation::stop() {
  Impl& m = *impl_;
  std::lock_guard lock(m.mu);
  if (!m.open) return false;
  m.open = false;
  m.push(stop_command());
  return true;
}

ThermoStationStatus ThermoStation::status() const {
  std::lock_guard lock(impl_->mu);
  return impl_->st;
}

void ThermoStation::drain() {
  Impl& m = *impl_;
  std::unique_lock lock(m.mu);
  m.done_cv.wait(lock, [&] { return m.queue.empty() && !m.executing; });
}

}  // namespace cfrp::daemon
