#include "daemon/thermo_scan.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <nlohmann/json.hpp>
#include <stdexcept>

#include "mapping/surface_projector.h"

namespace cfrp::daemon {
namespace {

using Clock = std::chrono::steady_clock;

constexpr const char* kReferencePrefix = "thermo-reference:";
constexpr std::uint32_t kBrickMagic = 0x52544643;  // "CFTR"
constexpr std::uint32_t kBrickVersion = 3;
constexpr std::uint32_t kMaxGates = 64;

// Reference brick: magic, version, viewpoint (u32), pose (16 f64, column-major 4×4), width,
// height (i32), width × height f32 phase (row-major); version 2 adds a u8 (1: a reflected-heat
// index follows) and width × height f32 heat index; version 3 adds the gate count (u32) and per
// gate its first and last frame (i32) and width × height f32 image. Little-endian host layout.
// Bricks of versions 1 and 2 are still read.
std::vector<std::uint8_t> encode_reference(std::uint32_t viewpoint, const ThermoReference& r) {
  if (r.phase.empty() || r.phase.type() != CV_32FC1) {
    throw std::invalid_argument("thermo reference: phase must be a non-empty CV_32FC1 image");
  }
  std::vector<std::uint8_t> out;
  auto put = [&](const void* p, std::size_t n) {
    const auto* b = static_cast<const std::uint8_t*>(p);
    out.insert(out.end(), b, b + n);
  };
  put(&kBrickMagic, 4);
  put(&kBrickVersion, 4);
  put(&viewpoint, 4);
  const Eigen::Matrix4d m = r.T_part_camera.matrix();
  put(m.data(), 16 * sizeof(double));
  const std::int32_t w = r.phase.cols, h = r.phase.rows;
  put(&w, 4);
  put(&h, 4);
  for (int v = 0; v < h; ++v) put(r.phase.ptr<float>(v), static_cast<std::size_t>(w) * 4);
  const bool heat = !r.heat_index.empty();
  if (heat && (r.heat_index.size() != r.phase.size() || r.heat_index.type() != CV_32FC1)) {
    throw std::invalid_argument(
        "thermo reference: heat index must be CV_32FC1 of the phase's size");
  }
  const std::uint8_t has_heat = heat ? 1 : 0;
  put(&has_heat, 1);
  if (heat) {
    for (int v = 0; v < h; ++v) put(r.heat_index.ptr<float>(v), static_cast<std::size_t>(w) * 4);
  }
  if (r.gates.size() != r.gate_frames.size() || r.gates.size() > kMaxGates) {
    throw std::invalid_argument("thermo reference: one gate image per gate, at most 64");
  }
  const auto ng = static_cast<std::uint32_t>(r.gates.size());
  put(&ng, 4);
  for (std::size_t i = 0; i < r.gates.size(); ++i) {
    const cv::Mat& g = r.gates[i];
    if (g.size() != r.phase.size() || g.type() != CV_32FC1) {
      throw std::invalid_argument("thermo reference: gate images must be CV_32FC1 of the phase's size");
    }
    const std::int32_t first = r.gate_frames[i].first, last = r.gate_frames[i].last;
    put(&first, 4);
    put(&last, 4);
    for (int v = 0; v < h; ++v) put(g.ptr<float>(v), static_cast<std::size_t>(w) * 4);
  }
  return out;
}

ThermoReference decode_reference(std::span<const std::uint8_t> bytes, std::int64_t key) {
  std::size_t at = 0;
  auto get = [&](void* p, std::size_t n) {
    if (at + n > bytes.size()) {
      throw store::StoreError("thermo reference brick " + std::to_string(key) + ": truncated");
    }
    std::memcpy(p, bytes.data() + at, n);
    at += n;
  };
  std::uint32_t magic = 0, version = 0, viewpoint = 0;
  get(&magic, 4);
  get(&version, 4);
  get(&viewpoint, 4);
  if (magic != kBrickMagic || version < 1 || version > kBrickVersion) {
    throw store::StoreError("thermo reference brick " + std::to_string(key) +
                            ": not a version-1 … 3 reference (magic/version)");
  }
  Eigen::Matrix4d m;
  get(m.data(), 16 * sizeof(double));
  std::int32_t w = 0, h = 0;
  get(&w, 4);
  get(&h, 4);
  if (w <= 0 || h <= 0 || w > 16384 || h > 16384) {
    throw store::StoreError("thermo reference brick " + std::to_string(key) + ": bad size");
  }
  ThermoReference r;
  r.T_part_camera.matrix() = m;
  r.phase.create(h, w, CV_32FC1);
  for (int v = 0; v < h; ++v) get(r.phase.ptr<float>(v), static_cast<std::size_t>(w) * 4);
  if (version >= 2) {
    std::uint8_t has_heat = 0;
    get(&has_heat, 1);
    if (has_heat > 1) {
      throw store::StoreError("thermo reference brick " + std::to_string(key) + ": bad heat flag");
    }
    if (has_heat) {
      r.heat_index.create(h, w, CV_32FC1);
      for (int v = 0; v < h; ++v) get(r.heat_index.ptr<float>(v), static_cast<std::size_t>(w) * 4);
    }
  }
  if (version >= 3) {
    std::uint32_t ng = 0;
    get(&ng, 4);
    if (ng > kMaxGates) {
      throw store::StoreError("thermo reference brick " + std::to_string(key) + ": bad gate count");
    }
    for (std::uint32_t i = 0; i < ng; ++i) {
      std::int32_t first = 0, last = 0;
      get(&first, 4);
      get(&last, 4);
      if (first < 1 || last < first) {
        throw store::StoreError("thermo reference brick " + std::to_string(key) + ": bad gate");
      }
      r.gate_frames.push_back({first, last});
      cv::Mat g(h, w, CV_32FC1);
      for (int v = 0; v < h; ++v) get(g.ptr<float>(v), static_cast<std::size_t>(w) * 4);
      r.gates.push_back(g);
    }
  }
  if (at != bytes.size()) {
    throw store::StoreError("thermo reference brick " + std::to_string(key) + ": trailing bytes");
  }
  return r;
}

double sparse_mean(const drivers::Frame& f) {
  const auto* p = reinterpret_cast<const std::uint16_t*>(f.pixels.data());
  double s = 0;
  std::size_t n = 0;
  for (int v = 0; v < f.height; v += 8) {
    for (int u = 0; u < f.width; u += 8) {
      s += p[static_cast<std::size_t>(v) * f.width + u];
      ++n;
    }
  }
  return n ? s / static_cast<double>(n) : 0.0;
}

}  // namespace

const char* to_string(ThermoReject reason) {
  switch (reason) {
    case ThermoReject::kNone:
      return "none";
    case ThermoReject::kFlashFailed:
      return "flash_failed";
    case ThermoReject::kNoFlash:
      return "no_flash";
    case ThermoReject::kWrongSize:
      return "wrong_size";
    case ThermoReject::kDroppedFrame:
      return "dropped_frame";
    case ThermoReject::kTooShort:
      return "too_short";
    case ThermoReject::kNoReference:
      return "no_reference";
    case ThermoReject::kProcessing:
      return "processing";
  }
  return "?";
}

std::vector<std::string> ThermoScanConfig::validate() const {
  std::vector<std::string> e;
  if (width < 16 || height < 16 || width > 8192 || height > 8192) {
    e.push_back("thermo: width/height must be 16 … 8192");
  }
  for (const auto& s : ppt.validate()) e.push_back("thermo.ppt: " + s);
  if (ppt.method == thermo::PptMethod::kFft) e.push_back("thermo.ppt: method fft cannot stream");
  if (!(flash_duration_s > 0 && flash_duration_s < 1)) {
    e.push_back("thermo: flash_duration_s must be in (0, 1)");
  }
  if (!(flash_min_rise_counts > 0)) e.push_back("thermo: flash_min_rise_counts must be > 0");
  if (max_frames_before_flash < 1) e.push_back("thermo: max_frames_before_flash must be ≥ 1");
  if (!(frame_timeout_s > 0)) e.push_back("thermo: frame_timeout_s must be > 0");
  for (const auto& s : phase.validate()) e.push_back("thermo.phase: " + s);
  for (const auto& s : segmentation.validate()) e.push_back("thermo.segmentation: " + s);
  for (const auto& s : comparison.validate()) e.push_back("thermo.comparison: " + s);
  for (const auto& s : gates.validate()) e.push_back("thermo.gates: " + s);
  for (const auto& s : gated.validate()) e.push_back("thermo.gated: " + s);
  return e;
}

std::int64_t save_reference_library(store::ScanStore& store, const std::string& part_type,
                                    const ThermoReferenceViews& views) {
  std::vector<std::vector<std::uint8_t>> blobs;
  std::vector<store::BrickView> bricks;
  for (const auto& [vp, ref] : views) blobs.push_back(encode_reference(vp, ref));
  std::size_t i = 0;
  for (const auto& [vp, ref] : views) {
    bricks.push_back({static_cast<std::int64_t>(vp), blobs[i++]});
  }
  store::ScanInfo info;
  info.part_name = kReferencePrefix + part_type;
  const std::int64_t id = store.create_scan(info);
  store.set_state(id, store::ScanState::kScanning);
  if (!bricks.empty()) store.checkpoint(id, bricks);
  nlohmann::json summary = {{"thermo_reference", part_type}, {"views", views.size()}};
  store.close_scan(id, store::ScanState::kDone, summary.dump());
  return id;
}

std::optional<ThermoReferenceViews> load_reference_library(const store::ScanStore& store,
                                                           const std::string& part_type) {
  std::optional<std::int64_t> newest;
  for (const auto& r : store.list_scans()) {
    if (r.info.part_name == kReferencePrefix + part_type && r.state == store::ScanState::kDone) {
      newest = r.id;  // list_scans is by id: the last match is the newest
    }
  }
  if (!newest) return std::nullopt;
  ThermoReferenceViews views;
  store.for_each_brick(*newest, [&](std::int64_t key, std::span<const std::uint8_t> bytes) {
    views[static_cast<std::uint32_t>(key)] = decode_reference(bytes, key);
  });
  return views;
}

struct ThermoScanRunner::Impl {
  ThermoScanConfig config;
  drivers::Camera* camera = nullptr;
  drivers::IlluminationController* illumination = nullptr;
  const geometry::TriangleMesh* mesh = nullptr;
  std::optional<geometry::PinholeCamera> ir_camera;
  Publisher* publisher = nullptr;
  store::ScanStore* store = nullptr;
  std::unique_ptr<mapping::SurfaceProjector> projector;
  std::unique_ptr<thermo::PptAccumulator> ppt;
  std::unique_ptr<thermo::HeatIndexAccumulator> heat;
  // The last frames before the flash (the heat index's baseline), a ring of kBaselineFrames.
  static constexpr int kBaselineFrames = 8;
  std::vector<cv::Mat> pre_flash;

  ThermoReferenceViews library;   // of the running scan's part type
  std::map<std::uint32_t, thermo::GatedReference> prepared;  // its gated side, per viewpoint
  ThermoReferenceViews recorded;  // reference mode
  std::string scan_id, part_type;
  std::optional<std::int64_t> store_scan;
  std::map<std::string, std::uint64_t> rejected;
  std::uint64_t defects = 0, publish_failures = 0, views_accepted = 0, views_total = 0;

  ThermoViewResult record(std::uint32_t viewpoint);
  void reject(ThermoViewResult& r, ThermoReject why, std::string reason) {
    r.reject = why;
    r.reason = std::move(reason);
    ++rejected[to_string(why)];
  }
  void store_view(const ThermoViewResult& r);
};

ThermoScanRunner::ThermoScanRunner(const ThermoScanConfig& config, drivers::Camera& camera,
                                   drivers::IlluminationController& illumination,
                                   const geometry::TriangleMesh& mesh,
                                   const geometry::PinholeCamera& ir_camera, Publisher& publisher,
                                   store::ScanStore& store)
    : impl_(std::make_unique<Impl>()) {
  const auto errors = config.validate();
  if (!errors.empty()) {
    std::string msg = "ThermoScanConfig:";
    for (const auto& e : errors) msg += " " + e + ";";
    throw std::invalid_argument(msg);
  }
  if (ir_camera.intrinsics().width != config.width ||
      ir_camera.intrinsics().height != config.height) {
    throw std::invalid_argument("ThermoScanRunner: IR camera model size differs from the config");
  }
  Impl& m = *impl_;
  m.config = config;
  m.config.ppt.first_frame = 0;  // the runner feeds exactly the N frames after the flash
  m.camera = &camera;
  m.illumination = &illumination;
  m.mesh = &mesh;
  m.ir_camera = ir_camera;
  m.publisher = &publisher;
  m.store = &store;
  m.projector = mapping::make_surface_projector(config.projector, mesh);
  m.ppt = std::make_unique<thermo::PptAccumulator>(m.config.ppt, config.width, config.height);
  m.heat = std::make_unique<thermo::HeatIndexAccumulator>(config.width, config.height);
  m.heat->set_gates(config.gates.gates(config.ppt.frame_period_s));
  m.pre_flash.resize(Impl::kBaselineFrames);
  for (cv::Mat& f : m.pre_flash) f.create(config.height, config.width, CV_16UC1);  // own buffers
}

ThermoScanRunner::~ThermoScanRunner() = default;

ThermoViewResult ThermoScanRunner::Impl::record(std::uint32_t viewpoint) {
  ThermoViewResult r;
  r.viewpoint = viewpoint;
  ++views_total;
  const auto timeout = std::chrono::duration_cast<geometry::Duration>(
      std::chrono::duration<double>(config.frame_timeout_s));
  while (camera->next_frame(geometry::Duration::zero())) {
  }  // stale frames from before the flash command
  if (!illumination->flash(config.flash_duration_s)) {
    reject(r, ThermoReject::kFlashFailed, "the illumination controller refused the flash");
    return r;
  }
  const int n = config.ppt.num_frames;
  auto size_ok = [&](const drivers::Frame& f) {
    return f.width == config.width && f.height == config.height &&
           (f.format == drivers::PixelFormat::kMono16 ||
            f.format == drivers::PixelFormat::kMono12) &&
           f.pixels.size() == static_cast<std::size_t>(f.width) * f.height * 2;
  };
  auto wrong_size = [&](const drivers::Frame& f) {
    reject(r, ThermoReject::kWrongSize,
           "wrong frame size " + std::to_string(f.width) + "x" + std::to_string(f.height) + " " +
               drivers::to_string(f.format) + ", expected " + std::to_string(config.width) + "x" +
               std::to_string(config.height) + " Mono16");
  };
  // Wait for the flash frame; the frames before it are the heat index's baseline.
  double last_mean = -1;
  int pre_seen = 0;
  std::uint64_t last_id = 0;
  bool flash = false;
  for (int k = 0; k < config.max_frames_before_flash && !flash; ++k) {
    auto f = camera->next_frame(timeout);
    if (!f) {
      reject(r, ThermoReject::kNoFlash,
             "no frame for " + std::to_string(config.frame_timeout_s) +
                 " s while waiting for the flash (" + std::to_string(k) + " frames seen)");
      return r;
    }
    ++r.frames_recorded;
    if (!size_ok(*f)) {
      wrong_size(*f);
      return r;
    }
    const double mean = sparse_mean(*f);
    if (last_mean >= 0 && mean - last_mean > config.flash_min_rise_counts) flash = true;
    if (!flash) {
      const cv::Mat img(f->height, f->width, CV_16UC1, f->pixels.data());
      img.copyTo(pre_flash[static_cast<std::size_t>(pre_seen % kBaselineFrames)]);
      ++pre_seen;
    }
    last_mean = mean;
    last_id = f->frame_id;
  }
  if (!flash) {
    reject(r, ThermoReject::kNoFlash,
           "no flash frame within " + std::to_string(config.max_frames_before_flash) +
               " frames (mean rise > " + std::to_string(config.flash_min_rise_counts) + " counts)");
    return r;
  }
  // The N frames after the flash, streamed into the PPT and the heat index.
  ppt->reset();
  heat->reset();
  for (int k = 0; k < std::min(pre_seen, kBaselineFrames); ++k) {
    heat->add_baseline(pre_flash[static_cast<std::size_t>(k)]);
  }
  for (int k = 0; k < n; ++k) {
    auto f = camera->next_frame(timeout);
    if (!f) {
      reject(r, ThermoReject::kTooShort,
             "sequence too short: " + std::to_string(k) + " of " + std::to_string(n) +
                 " frames after the flash (no frame for " + std::to_string(config.frame_timeout_s) +
                 " s)");
      return r;
    }
    ++r.frames_recorded;
    if (!size_ok(*f)) {
      wrong_size(*f);
      return r;
    }
    if (f->frame_id != last_id + 1) {
      reject(r, ThermoReject::kDroppedFrame,
             "dropped frame: frame id " + std::to_string(last_id) + " → " +
                 std::to_string(f->frame_id) + " (" + std::to_string(f->frame_id - last_id - 1) +
                 " lost) at frame " + std::to_string(k) + " of " + std::to_string(n) +
                 " after the flash");
      return r;
    }
    last_id = f->frame_id;
    const cv::Mat img(f->height, f->width, CV_16UC1, f->pixels.data());
    ppt->add_frame(img);
    heat->add_frame(img);
  }
  r.phase = ppt->result().phase.at(0).clone();
  r.heat_index = heat->result();  // empty without a frame before the flash
  r.gates = heat->gate_results();  //   as are the gate images; those past the N frames are
  while (!r.gates.empty() && r.gates.back().empty()) r.gates.pop_back();  // not compared
  ++views_accepted;
  return r;
}

void ThermoScanRunner::Impl::store_view(const ThermoViewResult& r) {
  if (!store_scan) return;
  nlohmann::json j = {{"viewpoint", r.viewpoint},
                      {"accepted", r.accepted()},
                      {"reason", r.reason},
                      {"frames_recorded", r.frames_recorded},
                      {"comparison", r.comparison},
                      {"heat_tested", r.heat_tested},
                      {"regions_dropped",
                       {{"sign_test", r.sign_rejected}, {"heat_test", r.heat_rejected}}}};
  nlohmann::json defects_json = nlohmann::json::array();
  for (std::size_t i = 0; i < r.regions.size(); ++i) {
    const auto& d = r.regions[i];
    defects_json.push_back(
        {{"index", i},
         {"kind", r.kinds[i]},
         {"area_px", d.area_px},
         {"area_mm2", d.area_m2 * 1e6},
         {"centroid_part_m", {d.centroid_part.x(), d.centroid_part.y(), d.centroid_part.z()}},
         {"faces", d.faces}});
  }
  j["defects"] = defects_json;
  const std::string text = j.dump();
  const store::BrickView b{static_cast<std::int64_t>(r.viewpoint),
                           {reinterpret_cast<const std::uint8_t*>(text.data()), text.size()}};
  try {
    store->checkpoint(*store_scan, {&b, 1});
  } catch (const std::exception&) {
    ++rejected["store_failed"];
  }
}

std::int64_t ThermoScanRunner::begin(const std::string& scan_id, const std::string& part_type,
                                     const store::ScanInfo& info) {
  Impl& m = *impl_;
  auto lib = load_reference_library(*m.store, part_type);
  m.library = lib ? std::move(*lib) : ThermoReferenceViews{};
  m.prepared.clear();
  m.part_type = part_type;
  m.views_accepted = m.views_total = 0;
  m.store_scan = m.store->create_scan(info);
  m.store->set_state(*m.store_scan, store::ScanState::kScanning);
  m.scan_id = scan_id.empty() ? "scan-" + std::to_string(*m.store_scan) : scan_id;
  return *m.store_scan;
}

ThermoViewResult ThermoScanRunner::in_position(std::uint32_t viewpoint,
                                               std::optional<geometry::Pose3> T_part_camera) {
  Impl& m = *impl_;
  ThermoViewResult r;
  r.viewpoint = viewpoint;
  const auto ref = m.library.find(viewpoint);
  if (ref == m.library.end()) {
    m.reject(
        r, ThermoReject::kNoReference,
        "no reference for part type '" + m.part_type + "' viewpoint " + std::to_string(viewpoint));
    m.store_view(r);
    return r;
  }
  try {
    r = m.record(viewpoint);
  } catch (const std::exception& e) {  // the drivers do not throw; belt and braces
    m.reject(r, ThermoReject::kProcessing, std::string("recording: ") + e.what());
  }
  if (!r.accepted()) {
    m.store_view(r);
    return r;
  }
  try {
    const geometry::Pose3 T = T_part_camera.value_or(ref->second.T_part_camera);
    const thermo::ViewGeometry geo = thermo::compute_view_geometry(*m.projector, *m.ir_camera, T);
    const auto t0 = Clock::now();
    if (ref->second.phase.size() != r.phase.size()) {
      throw std::runtime_error("reference phase image size differs from the camera's");
    }
    const cv::Mat ref8 = thermo::phase_to_8bit(ref->second.phase, geo.foreground, m.config.phase);
    const cv::Mat ref_mask = thermo::segment_glue(ref8, geo.foreground, m.config.segmentation);
    const cv::Mat a8 = thermo::phase_to_8bit(r.phase, geo.foreground, m.config.phase);
    const cv::Mat mask = thermo::segment_glue(a8, geo.foreground, m.config.segmentation);
    const ThermoReference& rf = ref->second;
    const bool heat = !rf.heat_index.empty() && rf.heat_index.size() == r.heat_index.size();
    // The gated comparison where the reference has the same gates (a library recorded with
    // other gates, or before them, runs the phase comparison).
    const std::vector<thermo::TimeGate> used(
        m.heat->gates().begin(),
        m.heat->gates().begin() + static_cast<std::ptrdiff_t>(r.gates.size()));
    const bool gated = m.config.method == thermo::ComparisonMethod::kGated && !r.gates.empty() &&
                       rf.gate_frames == used && rf.gates.front().size() == r.phase.size();
    if (gated && !m.prepared.count(viewpoint)) {
      m.prepared[viewpoint] = thermo::prepare_gated_reference(
          rf.gates, thermo::mean_times_s(used, m.config.ppt.frame_period_s), m.config.gated);
    }
    const thermo::Comparison c =
        gated ? thermo::compare_gated(r.gates, m.prepared.at(viewpoint), geo.foreground, mask,
                                      ref_mask, m.config.gated)
              : thermo::compare_with_reference(a8, mask, ref8, ref_mask, geo.foreground,
                                               m.config.comparison, {}, {},
                                               heat ? r.heat_index : cv::Mat(),
                                               heat ? rf.heat_index : cv::Mat());
    r.comparison = thermo::to_string(gated ? thermo::ComparisonMethod::kGated
                                           : thermo::ComparisonMethod::kPhase);
    r.heat_tested = c.heat_tested;
    r.sign_rejected = c.sign_rejected;
    r.heat_rejected = c.heat_rejected;
    r.regions = thermo::measure_regions(c.labels, c.num_regions, geo);
    r.processing_ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
    // Kind: from the glue masks under the region (thermo::classify_regions).
    const std::vector<thermo::DefectKind> kinds = thermo::classify_regions(c, mask, ref_mask);
    r.kinds.clear();
    for (std::size_t i = 0; i < r.regions.size(); ++i)
      r.kinds.emplace_back(thermo::to_string(kinds[static_cast<std::size_t>(r.regions[i].label)]));
  } catch (const std::exception& e) {
    r.regions.clear();
    r.kinds.clear();
    m.reject(r, ThermoReject::kProcessing, e.what());
    m.store_view(r);
    return r;
  }
  for (std::size_t i = 0; i < r.regions.size(); ++i) {
    const auto& reg = r.regions[i];
    DefectReport d;
    d.scan_id = m.scan_id;
    d.kind = r.kinds[i];
    d.viewpoint = viewpoint;
    d.defect_index = static_cast<std::uint32_t>(i);
    d.area_mm2 = reg.area_m2 * 1e6;
    d.area_px = static_cast<std::uint32_t>(reg.area_px);
    d.centroid_part = reg.centroid_part.cast<float>();
    d.faces.assign(reg.faces.begin(), reg.faces.end());
    if (m.publisher->publish_defect(d)) {
      ++m.defects;
    } else {
      ++m.publish_failures;
    }
  }
  m.store_view(r);
  return r;
}

std::string ThermoScanRunner::finish() {
  Impl& m = *impl_;
  nlohmann::json j = {{"thermography", true},
                      {"scan_id", m.scan_id},
                      {"part_type", m.part_type},
                      {"views", m.views_total},
                      {"views_accepted", m.views_accepted},
                      {"defects_published", m.defects},
                      {"publish_failures", m.publish_failures},
                      {"rejected", m.rejected}};
  const std::string s = j.dump();
  if (m.store_scan) {
    m.store->close_scan(*m.store_scan, store::ScanState::kDone, s);
    m.store_scan.reset();
  }
  return s;
}

ThermoViewResult ThermoScanRunner::record_reference(std::uint32_t viewpoint,
                                                    const geometry::Pose3& T_part_camera) {
  Impl& m = *impl_;
  ThermoViewResult r;
  try {
    r = m.record(viewpoint);
  } catch (const std::exception& e) {
    r.viewpoint = viewpoint;
    m.reject(r, ThermoReject::kProcessing, std::string("recording: ") + e.what());
  }
  if (r.accepted()) {
    ThermoReference ref{T_part_camera, r.phase.clone(), r.heat_index.clone(), {}, {}};
    for (std::size_t i = 0; i < r.gates.size(); ++i) {
      ref.gate_frames.push_back(m.heat->gates()[i]);
      ref.gates.push_back(r.gates[i].clone());
    }
    m.recorded[viewpoint] = std::move(ref);
  }
  return r;
}

std::int64_t ThermoScanRunner::save_references(const std::string& part_type) {
  Impl& m = *impl_;
  const std::int64_t id = save_reference_library(*m.store, part_type, m.recorded);
  m.recorded.clear();
  return id;
}

std::map<std::string, std::uint64_t> ThermoScanRunner::rejections() const {
  return impl_->rejected;
}
std::uint64_t ThermoScanRunner::defects_published() const { return impl_->defects; }
std::uint64_t ThermoScanRunner::publish_failures() const { return impl_->publish_failures; }

}  // namespace cfrp::daemon
