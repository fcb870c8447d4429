// DS1 method study (a diagnostic, not a test; not built by default): what limits the hand-eye
// reprojection RMS on the real data set ../shared/data/handeye-ds1 (docs/calibration.md, "What
// limits the RMS, measured"). Each variant is a change of method on the same 88 images: corner
// sub-pixel window, sector-based detector, robust loss and inlier RMS, outlier-view criterion,
// per-view PnP residual against the chain's, intrinsics refined jointly, pattern scale, target
// structure refined first (release-object method). Prints one line per variant (~5 min).
//
//   cmake --build BUILD --target calib_ds1_methods && BUILD/bin/calib_ds1_methods [DATA_DIR]
//   (any second argument: the baseline detector only)
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>

#include "calib/hand_eye.h"
#include "calib/intrinsics.h"
#include "calib/pattern.h"

namespace cfrp::calib {
namespace {

using geometry::Pose3;

std::string g_dir;  // the data set
const PatternSpec kSpec{PatternKind::kChessboard, 8, 6, 0.0285};

std::vector<Eigen::Vector2d> detect(const cv::Mat& gray, int win, bool sb) {
  const cv::Size size(8, 6);
  std::vector<cv::Point2f> pts;
  bool found = false;
  if (!sb)
    found = cv::findChessboardCorners(gray, size, pts,
                                      cv::CALIB_CB_NORMALIZE_IMAGE | cv::CALIB_CB_FAST_CHECK);
  const bool classic = found;
  if (!found) {
    found = cv::findChessboardCornersSB(
        gray, size, pts, cv::CALIB_CB_NORMALIZE_IMAGE | (sb ? cv::CALIB_CB_ACCURACY : 0));
    std::reverse(pts.begin(), pts.end());
  }
  if (found && win > 0 && (classic || !sb))
    cv::cornerSubPix(gray, pts, cv::Size(win, win), cv::Size(-1, -1),
                     cv::TermCriteria(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 50, 1e-3));
  std::vector<Eigen::Vector2d> out;
  if (!found) return out;
  for (auto& p : pts) out.emplace_back(p.x, p.y);
  return out;
}

struct Data {
  std::vector<Pose3> T;
  std::vector<cv::Mat> img;
};

Data load() {
  Data d;
  std::ifstream in(g_dir + "/robot_cali.txt");
  int n = 0;
  in >> n;
  for (int i = 0; i < n; ++i) {
    Eigen::Matrix4d M;
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c) in >> M(r, c);
    Pose3 T;
    T.matrix() = M;
    T.translation() *= 1e-3;
    d.T.push_back(T);
    char name[64];
    std::snprintf(name, sizeof name, "%s/image%02d.png", g_dir.c_str(), i);
    d.img.push_back(cv::imread(name, cv::IMREAD_GRAYSCALE));
  }
  return d;
}

double deg(double r) { return r * 180 / M_PI; }

struct Fit {
  HandEyeResult r;
  double opencv_deg = 0, opencv_mm = 0;
};

Fit fit(const std::vector<HandEyeSample>& s, const geometry::CameraIntrinsics& K, RobustLoss loss,
        bool refine_k = false, bool scale = false) {
  HandEyeOptions o;
  o.pattern = kSpec;
  o.refinement.loss = loss;
  o.refinement.refine_intrinsics = refine_k;
  o.refinement.refine_pattern_scale = scale;
  Fit f;
  f.r = calibrate_hand_eye(s, geometry::PinholeCamera(K), o);
  const auto [Xo, Yo] = robot_world_hand_eye_opencv(f.r.T_base_flange, f.r.T_camera_pattern);
  f.opencv_deg = deg(geometry::rotation_angle_between(Xo, f.r.T_flange_camera));
  f.opencv_mm = 1e3 * geometry::translation_distance(Xo, f.r.T_flange_camera);
  return f;
}

void print(const char* name, const Fit& f) {
  std::printf(
      "%-34s corner %.3f  coord %.3f  | vs OpenCV %.3f deg %.2f mm | X t=(%.1f %.1f %.1f) mm\n",
      name, f.r.rms_px, f.r.rms_per_coordinate_px, f.opencv_deg, f.opencv_mm,
      1e3 * f.r.T_flange_camera.translation().x(), 1e3 * f.r.T_flange_camera.translation().y(),
      1e3 * f.r.T_flange_camera.translation().z());
}

// Per-corner residual norms of a fit (fixed intrinsics K).
std::vector<double> corner_errors(const HandEyeResult& r, const geometry::CameraIntrinsics& K,
                                  const std::vector<Eigen::Vector3d>& pts, double scale = 1.0) {
  geometry::PinholeCamera cam(K);
  std::vector<double> e;
  const Pose3 Xi = r.T_flange_camera.inverse();
  for (std::size_t i = 0; i < r.T_base_flange.size(); ++i) {
    const Pose3 Tcp = Xi * r.T_base_flange[i].inverse() * r.T_base_pattern;
    for (std::size_t j = 0; j < pts.size(); ++j) {
      const auto uv = cam.project(Tcp * (scale * pts[j]));
      e.push_back((*uv - r.corners[i][j]).norm());
    }
  }
  return e;
}

double rms(const std::vector<double>& e) {
  double s = 0;
  for (double x : e) s += x * x;
  return std::sqrt(s / static_cast<double>(e.size()));
}
double median(std::vector<double> v) {
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

double pnp_rms(const std::vector<Eigen::Vector2d>& c, const std::vector<Eigen::Vector3d>& pts,
               const geometry::CameraIntrinsics& K) {
  const auto T = pattern_pose(c, pts, K);
  geometry::PinholeCamera cam(K);
  double s = 0;
  for (std::size_t j = 0; j < pts.size(); ++j)
    s += (*cam.project(*T * pts[j]) - c[j]).squaredNorm();
  return std::sqrt(s / pts.size());
}

int run(int argc, char** argv) {
  g_dir = argc > 1 ? argv[1] : std::string(CFRP_SOURCE_DIR) + "/../shared/data/handeye-ds1";
  const Data d = load();
  if (d.T.empty()) {
    std::fprintf(stderr, "no data set in %s\n", g_dir.c_str());
    return 2;
  }
  const auto pts = kSpec.points();
  auto make = [&](int win, bool sb, geometry::CameraIntrinsics* K, double* krms) {
    std::vector<HandEyeSample> s;
    std::vector<IntrinsicsView> v;
    for (std::size_t i = 0; i < d.T.size(); ++i) {
      char name[32];
      std::snprintf(name, sizeof name, "image%02zu.png", i);
      auto c = win == 5 && !sb ? *detect_pattern(d.img[i], kSpec) : detect(d.img[i], win, sb);
      if (c.empty()) {
        std::printf("  %s not found\n", name);
        continue;
      }
      s.push_back({name, d.T[i], c});
      v.push_back({name, c});
    }
    IntrinsicsOptions io;
    io.pattern = kSpec;
    io.width = 640;
    io.height = 480;
    io.max_view_rms_px = 1e9;
    const auto KR = calibrate_intrinsics(v, io);
    *K = KR.intrinsics;
    *krms = KR.rms_px;
    return s;
  };

  // (2) detection / sub-pixel window.
  geometry::CameraIntrinsics K;
  double krms = 0;
  std::vector<HandEyeSample> base;
  for (auto [win, sb] : {std::pair{5, false}, {3, false}, {7, false}, {11, false}, {0, true}}) {
    if (argc > 2 && !(win == 5 && !sb)) continue;
    geometry::CameraIntrinsics Kw;
    auto s = make(win, sb, &Kw, &krms);
    const Fit f = fit(s, Kw, RobustLoss::kHuber);
    char name[80];
    std::snprintf(name, sizeof name, "%s win %d (%zu imgs, intr %.3f)", sb ? "SB+acc" : "classic",
                  win, s.size(), krms);
    print(name, f);
    if (win == 5 && !sb) {
      K = Kw;
      base = s;
    }
  }

  // (3) loss.
  const Fit fh = fit(base, K, RobustLoss::kHuber), fl = fit(base, K, RobustLoss::kNone),
            fc = fit(base, K, RobustLoss::kCauchy);
  print("huber 1px", fh);
  print("least squares", fl);
  print("cauchy 1px", fc);
  for (const Fit* f : {&fh, &fl, &fc}) {
    auto e = corner_errors(f->r, K, pts);
    const double med = median(e);
    // Inliers: ||e|| <= 3 * robust sigma of the norm (sigma from the median of a Rayleigh norm).
    const double sigma = med / std::sqrt(2 * std::log(2.0));
    std::vector<double> in;
    for (double x : e)
      if (x <= 3 * sigma) in.push_back(x);
    std::printf(
        "   all %zu rms %.3f (check %.3f) | median %.3f, sigma %.3f | inliers (<= 3 sigma = %.2f "
        "px) %zu rms %.3f\n",
        e.size(), rms(e), f->r.rms_px, med, sigma, 3 * sigma, in.size(), rms(in));
  }

  // (4) outlier views: view RMS > median + 3 * 1.4826 * MAD.
  std::vector<double> vr;
  for (const auto& x : fh.r.residuals) vr.push_back(x.rms_px);
  const double vm = median(vr);
  std::vector<double> dev;
  for (double x : vr) dev.push_back(std::abs(x - vm));
  const double mad = 1.4826 * median(dev);
  std::vector<double> sorted = vr;
  std::sort(sorted.begin(), sorted.end());
  std::printf("view rms: min %.3f median %.3f max %.3f, MAD-sigma %.3f, threshold %.3f; p90 %.3f\n",
              sorted.front(), vm, sorted.back(), mad, vm + 3 * mad, sorted[sorted.size() * 9 / 10]);
  std::vector<HandEyeSample> kept;
  for (std::size_t i = 0; i < base.size(); ++i) {
    if (vr[i] > vm + 3 * mad)
      std::printf("  outlier view %s %.3f px\n", base[i].id.c_str(), vr[i]);
    else
      kept.push_back(base[i]);
  }
  if (kept.size() < base.size()) {
    const Fit fk = fit(kept, K, RobustLoss::kHuber);
    print("huber, outlier views removed", fk);
  }

  // (5) the residual's nature: per-view PnP fit vs chain; implied robot pose error.
  std::vector<double> pnp;
  for (const auto& c : fh.r.corners) pnp.push_back(pnp_rms(c, pts, K));
  std::printf("per-view PnP rms (same K): median %.3f, rms over views %.3f\n", median(pnp),
              rms(pnp));
  {
    std::vector<double> et, er;
    Eigen::MatrixXd A(fh.r.T_base_flange.size(), 4);
    Eigen::MatrixXd bt(fh.r.T_base_flange.size(), 3);
    for (std::size_t i = 0; i < fh.r.T_base_flange.size(); ++i) {
      // Robot error E in the flange frame: Y = B E X A  ->  E = B^-1 Y A^-1 X^-1.
      const Pose3 E = fh.r.T_base_flange[i].inverse() * fh.r.T_base_pattern *
                      fh.r.T_camera_pattern[i].inverse() * fh.r.T_flange_camera.inverse();
      et.push_back(1e3 * E.translation().norm());
      er.push_back(deg(Eigen::AngleAxisd(E.linear()).angle()));
      const Eigen::Vector3d p = fh.r.T_base_flange[i].translation();
      A.row(i) << 1, p.x(), p.y(), p.z();
      bt.row(i) = 1e3 * (fh.r.T_base_flange[i].linear() * E.translation()).transpose();
    }
    {
      std::vector<double> dc, da;
      const Eigen::Vector3d c(0.0285 * 3.5, 0.0285 * 2.5, 0);
      for (std::size_t i = 0; i < fh.r.T_base_flange.size(); ++i) {
        const Pose3 Ap =
            fh.r.T_flange_camera.inverse() * fh.r.T_base_flange[i].inverse() * fh.r.T_base_pattern;
        const Pose3& A_pnp = fh.r.T_camera_pattern[i];
        const Eigen::Vector3d diff = Ap * c - A_pnp * c;
        dc.push_back(1e3 * diff.norm());
        da.push_back(deg(geometry::rotation_angle_between(Ap, A_pnp)));
        if (i < 3)
          std::printf("  view %zu: centre at %.0f mm, diff (%.2f %.2f %.2f) mm, %.3f deg\n", i,
                      1e3 * (A_pnp * c).norm(), 1e3 * diff.x(), 1e3 * diff.y(), 1e3 * diff.z(),
                      da.back());
      }
      std::printf(
          "chain vs PnP pattern pose (camera frame): centre %.3f mm rms, rotation %.4f deg rms\n",
          rms(dc), rms(da));
    }
    std::printf(
        "implied robot pose error per station (rms): %.3f mm, %.4f deg; max %.3f mm %.4f deg\n",
        rms(et), rms(er), *std::max_element(et.begin(), et.end()),
        *std::max_element(er.begin(), er.end()));
    // How much of it is a smooth function of the robot position (systematic, kinematic)?
    const Eigen::MatrixXd coef = A.colPivHouseholderQr().solve(bt);
    const double tot = bt.squaredNorm(), resid = (bt - A * coef).squaredNorm();
    std::printf(
        "  translation error (base frame) explained by an affine function of the flange position: "
        "%.1f %%\n",
        100 * (1 - resid / tot));
    // Poses in the reading used: translation spread.
    Eigen::Vector3d lo = Eigen::Vector3d::Constant(1e9), hi = -lo;
    for (const auto& T : fh.r.T_base_flange) {
      lo = lo.cwiseMin(T.translation());
      hi = hi.cwiseMax(T.translation());
    }
    std::printf("  flange position range (m): %.3f %.3f %.3f\n", hi.x() - lo.x(), hi.y() - lo.y(),
                hi.z() - lo.z());
  }

  // (1) intrinsics refined jointly.
  const Fit fk = fit(base, K, RobustLoss::kHuber, true);
  print("huber + intrinsics", fk);
  const auto& K2 = fk.r.intrinsics;
  std::printf(
      "  K: fx %.2f->%.2f fy %.2f->%.2f cx %.2f->%.2f cy %.2f->%.2f k1 %.4f->%.4f k2 %.4f->%.4f\n",
      K.fx, K2.fx, K.fy, K2.fy, K.cx, K2.cx, K.cy, K2.cy, K.distortion.k1, K2.distortion.k1,
      K.distortion.k2, K2.distortion.k2);
  std::vector<double> pnp2;
  for (const auto& c : fk.r.corners) pnp2.push_back(pnp_rms(c, pts, K2));
  std::printf(
      "  per-view PnP rms with the jointly refined K: median %.3f, rms %.3f (fixed K: %.3f)\n",
      median(pnp2), rms(pnp2), rms(pnp));
  // OpenCV with PnP poses under the joint K.
  {
    std::vector<Pose3> Tcp;
    for (const auto& c : fk.r.corners) Tcp.push_back(*pattern_pose(c, pts, K2));
    const auto [Xo, Yo] = robot_world_hand_eye_opencv(fk.r.T_base_flange, Tcp);
    std::printf(
        "  vs OpenCV with PnP under the joint K: %.3f deg %.2f mm; vs fixed-K hand-eye %.3f deg "
        "%.2f mm\n",
        deg(geometry::rotation_angle_between(Xo, fk.r.T_flange_camera)),
        1e3 * geometry::translation_distance(Xo, fk.r.T_flange_camera),
        deg(geometry::rotation_angle_between(fh.r.T_flange_camera, fk.r.T_flange_camera)),
        1e3 * geometry::translation_distance(fh.r.T_flange_camera, fk.r.T_flange_camera));
  }
  const Fit fs = fit(base, K, RobustLoss::kHuber, false, true);
  print("huber + pattern scale", fs);
  std::printf("  scale %.5f +- %.5f\n", fs.r.pattern_scale, fs.r.sigma_pattern_scale);

  // Target structure refined (release-object method, calibrateCameraRO) as Caliban does.
  {
    std::vector<std::vector<cv::Point3f>> obj;
    std::vector<std::vector<cv::Point2f>> img;
    std::vector<cv::Point3f> o;
    for (const auto& p : pts) o.emplace_back(p.x(), p.y(), p.z());
    for (const auto& s : base) {
      obj.push_back(o);
      std::vector<cv::Point2f> c;
      for (const auto& x : s.corners) c.emplace_back(x.x(), x.y());
      img.push_back(c);
    }
    cv::Mat Km, dist, newObj;
    std::vector<cv::Mat> rv, tv;
    const double r = cv::calibrateCameraRO(obj, img, cv::Size(640, 480), 7, Km, dist, rv, tv,
                                           newObj, cv::CALIB_FIX_K3);
    geometry::CameraIntrinsics K3 = K;
    K3.fx = Km.at<double>(0, 0);
    K3.fy = Km.at<double>(1, 1);
    K3.cx = Km.at<double>(0, 2);
    K3.cy = Km.at<double>(1, 2);
    K3.distortion = {dist.at<double>(0), dist.at<double>(1), dist.at<double>(2), dist.at<double>(3),
                     dist.at<double>(4)};
    std::vector<Eigen::Vector3d> np;
    double maxz = 0;
    for (int j = 0; j < newObj.rows * newObj.cols; ++j) {
      const cv::Point3f q = newObj.at<cv::Point3f>(j);
      np.emplace_back(q.x, q.y, q.z);
      maxz = std::max(maxz, std::abs(double(q.z)));
    }
    std::printf("calibrateCameraRO: rms %.3f px, max |z| of the target %.3f mm\n", r, 1e3 * maxz);
    // Re-run the hand-eye with the refined target (pattern poses from PnP on the new points).
    std::vector<Pose3> Tcp;
    for (const auto& c : fh.r.corners) Tcp.push_back(*pattern_pose(c, np, K3));
    const Pose3 X0 = hand_eye_park(fh.r.T_base_flange, Tcp);
    const Pose3 Y0 = average_base_pattern(fh.r.T_base_flange, Tcp, X0);
    RefineOptions ro;
    for (RobustLoss l : {RobustLoss::kHuber, RobustLoss::kNone}) {
      ro.loss = l;
      for (bool sc : {false, true}) {
        ro.refine_pattern_scale = sc;
        const RefineResult rr =
            refine_hand_eye({fh.r.T_base_flange, fh.r.corners, np}, K3, X0, Y0, ro);
        const auto [Xo, Yo] = robot_world_hand_eye_opencv(fh.r.T_base_flange, Tcp);
        std::printf(
            "  RO target, %s%s: corner %.3f coord %.3f | vs OpenCV %.3f deg %.2f mm | vs fixed "
            "%.3f deg %.2f mm\n",
            l == RobustLoss::kHuber ? "huber" : "LS", sc ? " + scale" : "", rr.rms_px,
            rr.rms_per_coordinate_px, deg(geometry::rotation_angle_between(Xo, rr.T_flange_camera)),
            1e3 * geometry::translation_distance(Xo, rr.T_flange_camera),
            deg(geometry::rotation_angle_between(fh.r.T_flange_camera, rr.T_flange_camera)),
            1e3 * geometry::translation_distance(fh.r.T_flange_camera, rr.T_flange_camera));
      }
    }
  }
  return 0;
}

}  // namespace
}  // namespace cfrp::calib

int main(int argc, char** argv) { return cfrp::calib::run(argc, argv); }
