#include "calib/hand_eye.h"

#include <Eigen/Dense>
#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>
#include <set>
#include <sstream>

namespace cfrp::calib {
namespace {

using Eigen::Matrix3d;
using Eigen::Vector2d;
using Eigen::Vector3d;
using geometry::Pose3;

constexpr double kDeg = geometry::kPi / 180.0;

Matrix3d skew(const Vector3d& v) {
  Matrix3d S;
  S << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return S;
}

Vector3d log_so3(const Matrix3d& R) {
  const Eigen::AngleAxisd aa(R);
  return aa.angle() * aa.axis();
}

Matrix3d exp_so3(const Vector3d& w) {
  const double a = w.norm();
  if (a < 1e-300) return Matrix3d::Identity() + skew(w);
  return Eigen::AngleAxisd(a, w / a).toRotationMatrix();
}

Matrix3d project_to_so3(const Matrix3d& M) {
  Eigen::JacobiSVD<Matrix3d> svd(M, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Matrix3d D = Matrix3d::Identity();
  D(2, 2) = (svd.matrixU() * svd.matrixV().transpose()).determinant() < 0 ? -1 : 1;
  return svd.matrixU() * D * svd.matrixV().transpose();
}

Pose3 make_pose(const Matrix3d& R, const Vector3d& t) {
  Pose3 T = Pose3::Identity();
  T.linear() = R;
  T.translation() = t;
  return T;
}

// Intrinsics as a parameter block: fx fy cx cy k1 k2 p1 p2 k3.
using KBlock = std::array<double, 9>;
KBlock to_block(const geometry::CameraIntrinsics& K) {
  const auto& d = K.distortion;
  return {K.fx, K.fy, K.cx, K.cy, d.k1, d.k2, d.p1, d.p2, d.k3};
}
geometry::CameraIntrinsics from_block(const KBlock& b, const geometry::CameraIntrinsics& like) {
  geometry::CameraIntrinsics K = like;
  K.fx = b[0];
  K.fy = b[1];
  K.cx = b[2];
  K.cy = b[3];
  K.distortion = {b[4], b[5], b[6], b[7], b[8]};
  return K;
}

// The camera model of geometry/camera.h, inline so the intrinsics can be varied.
Vector2d project(const KBlock& k, const Vector3d& p) {
  const double x = p.x() / p.z(), y = p.y() / p.z();
  const double r2 = x * x + y * y;
  const double radial = 1 + r2 * (k[4] + r2 * (k[5] + r2 * k[8]));
  const double xd = x * radial + 2 * k[6] * x * y + k[7] * (r2 + 2 * x * x);
  const double yd = y * radial + k[6] * (r2 + 2 * y * y) + 2 * k[7] * x * y;
  return {k[0] * xd + k[2], k[1] * yd + k[3]};
}

double reprojection_rms(const std::vector<Pose3>& T_base_flange,
                        const std::vector<std::vector<Vector2d>>& corners,
                        const std::vector<Vector3d>& points, const KBlock& k, const Pose3& X,
                        const Pose3& Y) {
  double sum = 0;
  std::size_t n = 0;
  for (std::size_t i = 0; i < T_base_flange.size(); ++i) {
    const Pose3 T_camera_pattern = X.inverse() * T_base_flange[i].inverse() * Y;
    for (std::size_t j = 0; j < points.size(); ++j) {
      const Vector3d p = T_camera_pattern * points[j];
      const double e2 = p.z() > 1e-9 ? (project(k, p) - corners[i][j]).squaredNorm() : 1e12;
      sum += e2;
      ++n;
    }
  }
  return n ? std::sqrt(sum / static_cast<double>(n)) : 0.0;
}

void to_cv(const std::vector<Pose3>& poses, std::vector<cv::Mat>& R, std::vector<cv::Mat>& t) {
  R.clear();
  t.clear();
  for (const auto& T : poses) {
    cv::Mat r, tt;
    const Matrix3d Rm = T.linear();
    const Vector3d tv = T.translation();
    cv::eigen2cv(Rm, r);
    cv::eigen2cv(tv, tt);
    R.push_back(r);
    t.push_back(tt);
  }
}

// Median (upper median for an even count); 0 for none.
double median_of(std::vector<double> v) {
  if (v.empty()) return 0;
  const auto mid = v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2);
  std::nth_element(v.begin(), mid, v.end());
  return *mid;
}

}  // namespace

const char* to_string(HandEyeMethod m) {
  switch (m) {
    case HandEyeMethod::kTsai:
      return "tsai";
    case HandEyeMethod::kPark:
      return "park";
    case HandEyeMethod::kHoraud:
      return "horaud";
    case HandEyeMethod::kAndreff:
      return "andreff";
    case HandEyeMethod::kDaniilidis:
      return "daniilidis";
  }
  return "?";
}

HandEyeMethod parse_hand_eye_method(const std::string& name) {
  for (auto m : {HandEyeMethod::kTsai, HandEyeMethod::kPark, HandEyeMethod::kHoraud,
                 HandEyeMethod::kAndreff, HandEyeMethod::kDaniilidis}) {
    if (name == to_string(m)) return m;
  }
  throw std::invalid_argument("unknown hand-eye method '" + name +
                              "' (valid: tsai, park, horaud, andreff, daniilidis)");
}

// ---------------------------------------------------------------------------------------------
// Input checks.

void check_pose_samples(const std::vector<std::string>& ids, const std::vector<Pose3>& T,
                        const HandEyeChecks& c) {
  std::vector<std::string> errors;
  if (ids.size() != T.size()) throw HandEyeError("internal: ids and poses differ in count");
  if (static_cast<int>(T.size()) < c.min_samples) {
    errors.push_back("only " + std::to_string(T.size()) + " usable samples; at least " +
                     std::to_string(c.min_samples) + " are needed (more than 10 recommended)");
  }
  std::set<std::string> seen;
  for (std::size_t i = 0; i < T.size(); ++i) {
    if (!seen.insert(ids[i]).second) errors.push_back("sample id '" + ids[i] + "' appears twice");
    if (!T[i].matrix().allFinite()) {
      errors.push_back("sample '" + ids[i] + "': T_base_flange has non-finite entries");
      continue;
    }
    const Matrix3d R = T[i].linear();
    const double orth = (R.transpose() * R - Matrix3d::Identity()).cwiseAbs().maxCoeff();
    const double det = R.determinant();
    if (orth > c.orthonormal_tol || std::abs(det - 1) > c.orthonormal_tol) {
      std::ostringstream s;
      s << "sample '" << ids[i]
        << "': the rotation of T_base_flange is not orthonormal (max |RᵀR − I| = " << orth
        << ", det = " << det << "); give a proper rotation (unit quaternion or an "
        << "orthonormal matrix, not Euler angles in the wrong unit)";
      errors.push_back(s.str());
    }
  }
  if (!errors.empty()) {
    std::string m = "hand-eye input rejected:";
    for (const auto& e : errors) m += "\n  " + e;
    throw HandEyeError(m);
  }
  // Duplicates (any pair).
  for (std::size_t i = 0; i < T.size(); ++i) {
    for (std::size_t j = i + 1; j < T.size(); ++j) {
      if (geometry::translation_distance(T[i], T[j]) < c.duplicate_translation_m &&
          geometry::rotation_angle_between(T[i], T[j]) < c.duplicate_rotation_deg * kDeg) {
        errors.push_back("samples '" + ids[i] + "' and '" + ids[j] +
                         "' have the same robot pose (duplicated sample, or a pose that was not "
                         "updated after the move): remove one, or re-read the pose");
      }
    }
  }
  // Rotation diversity: axes of the relative motions with a clear rotation.
  std::vector<Vector3d> axes;
  double max_angle = 0;
  for (std::size_t i = 0; i < T.size(); ++i) {
    for (std::size_t j = i + 1; j < T.size(); ++j) {
      const Eigen::AngleAxisd aa(Matrix3d(T[i].linear().transpose() * T[j].linear()));
      max_angle = std::max(max_angle, aa.angle());
      if (aa.angle() >= c.min_pair_rotation_deg * kDeg) axes.push_back(aa.axis());
    }
  }
  double best_axis_angle = 0;
  for (std::size_t i = 0; i < axes.size() && best_axis_angle < c.min_axis_angle_deg * kDeg; ++i) {
    for (std::size_t j = i + 1; j < axes.size(); ++j) {
      const double a = std::acos(std::min(1.0, std::abs(axes[i].dot(axes[j]))));
      best_axis_angle = std::max(best_axis_angle, a);
    }
  }
  if (errors.empty() && best_axis_angle < c.min_axis_angle_deg * kDeg) {
    std::ostringstream s;
    s.precision(3);
    s << "too little rotation diversity: the hand-eye rotation needs relative motions about at "
         "least 2 clearly non-parallel axes (≥ "
      << c.min_axis_angle_deg << "° apart), each rotating ≥ " << c.min_pair_rotation_deg
      << "°; the samples have " << axes.size() << " such motions, largest rotation "
      << max_angle / kDeg << "°, largest angle between their axes " << best_axis_angle / kDeg
      << "°. Add poses tilted about two different axes (e.g. ±20° about the camera's X and Y)";
    errors.push_back(s.str());
  }
  if (!errors.empty()) {
    std::string m = "hand-eye input rejected:";
    for (const auto& e : errors) m += "\n  " + e;
    throw HandEyeError(m);
  }
}

// ---------------------------------------------------------------------------------------------
// Closed forms.

Pose3 hand_eye_tsai(const std::vector<Pose3>& Tbf, const std::vector<Pose3>& Tcp) {
  // Tsai & Lenz 1989: with p = 2 sin(θ/2) n for A and B, and g = tan(φ/2) u for R_X,
  //   (p_A + p_B) × g = p_A − p_B  ⇔  skew(p_A + p_B) g = p_B − p_A   (stacked, least squares),
  // then (R_A − I) t_X = R_X t_B − t_A.
  const std::size_t n = Tbf.size();
  if (n < 3 || Tcp.size() != n) throw HandEyeError("Tsai: need ≥ 3 samples of both poses");
  const std::size_t pairs = n * (n - 1) / 2;
  Eigen::MatrixXd M(3 * pairs, 3);
  Eigen::VectorXd rhs(3 * pairs);
  std::vector<Pose3> As, Bs;
  As.reserve(pairs);
  Bs.reserve(pairs);
  std::size_t k = 0;
  for (std::size_t i = 0; i < n; ++i) {
    for (std::size_t j = i + 1; j < n; ++j, ++k) {
      const Pose3 A = Tbf[i].inverse() * Tbf[j];
      const Pose3 B = Tcp[i] * Tcp[j].inverse();
      As.push_back(A);
      Bs.push_back(B);
      const Eigen::AngleAxisd aa(Matrix3d(A.linear())), ab(Matrix3d(B.linear()));
      const Vector3d pa = 2 * std::sin(aa.angle() / 2) * aa.axis();
      const Vector3d pb = 2 * std::sin(ab.angle() / 2) * ab.axis();
      M.block<3, 3>(3 * k, 0) = skew(pa + pb);
      rhs.segment<3>(3 * k) = pb - pa;
    }
  }
  const Vector3d g = M.colPivHouseholderQr().solve(rhs);
  const double gn = g.norm();
  const Matrix3d R = gn < 1e-300 ? Matrix3d::Identity()
                                 : Eigen::AngleAxisd(2 * std::atan(gn), g / gn).toRotationMatrix();
  return make_pose(R, hand_eye_translation(Tbf, Tcp, R));
}

Pose3 hand_eye_park(const std::vector<Pose3>& Tbf, const std::vector<Pose3>& Tcp) {
  // Park & Martin 1994: α = log R_A = R_X β, β = log R_B; M = Σ β αᵀ, R_X = (MᵀM)^(-1/2) Mᵀ.
  const std::size_t n = Tbf.size();
  if (n < 3 || Tcp.size() != n) throw HandEyeError("Park: need ≥ 3 samples of both poses");
  Matrix3d M = Matrix3d::Zero();
  for (std::size_t i = 0; i < n; ++i) {
    for (std::size_t j = i + 1; j < n; ++j) {
      const Pose3 A = Tbf[i].inverse() * Tbf[j];
      const Pose3 B = Tcp[i] * Tcp[j].inverse();
      M += log_so3(B.linear()) * log_so3(A.linear()).transpose();
    }
  }
  Eigen::SelfAdjointEigenSolver<Matrix3d> es(M.transpose() * M);
  const Vector3d ev = es.eigenvalues();
  if (ev.minCoeff() <= 1e-18 * std::max(1.0, ev.maxCoeff())) {
    throw HandEyeError("Park: the rotation axes of the motions span less than 2 directions");
  }
  const Matrix3d inv_sqrt = es.eigenvectors() * ev.cwiseSqrt().cwiseInverse().asDiagonal() *
                            es.eigenvectors().transpose();
  const Matrix3d R = project_to_so3(inv_sqrt * M.transpose());
  return make_pose(R, hand_eye_translation(Tbf, Tcp, R));
}

Eigen::Vector3d hand_eye_translation(const std::vector<Pose3>& Tbf, const std::vector<Pose3>& Tcp,
                                     const Matrix3d& R) {
  const std::size_t n = Tbf.size();
  const std::size_t pairs = n * (n - 1) / 2;
  Eigen::MatrixXd C(3 * pairs, 3);
  Eigen::VectorXd d(3 * pairs);
  std::size_t k = 0;
  for (std::size_t i = 0; i < n; ++i) {
    for (std::size_t j = i + 1; j < n; ++j, ++k) {
      const Pose3 A = Tbf[i].inverse() * Tbf[j];
      const Pose3 B = Tcp[i] * Tcp[j].inverse();
      C.block<3, 3>(3 * k, 0) = A.linear() - Matrix3d::Identity();
      d.segment<3>(3 * k) = R * B.translation() - A.translation();
    }
  }
  // Minimum-norm least squares (directions no motion constrains stay 0).
  Eigen::CompleteOrthogonalDecomposition<Eigen::MatrixXd> cod(C);
  cod.setThreshold(1e-2);  // directions with (R_A − I) singular values below 1 % of the largest:
                           // unobserved (e.g. along the axis of rolls only); left at 0
  return cod.solve(d);
}

Eigen::Matrix3d hand_eye_rotation_from_translations(const std::vector<Pose3>& Tbf,
                                                    const std::vector<Pose3>& Tcp) {
  // Relative to sample 0: t_A = R_X t_B when R_A = I (Kabsch on the translation pairs).
  const std::size_t n = Tbf.size();
  if (n < 3 || Tcp.size() != n) {
    throw HandEyeError("rotation from translations: need ≥ 3 samples of both poses");
  }
  Matrix3d H = Matrix3d::Zero();
  std::vector<Vector3d> dirs;
  for (std::size_t j = 1; j < n; ++j) {
    const Pose3 A = Tbf[0].inverse() * Tbf[j];
    const Pose3 B = Tcp[0] * Tcp[j].inverse();
    H += B.translation() * A.translation().transpose();
    if (A.translation().norm() > 1e-6) dirs.push_back(A.translation().normalized());
  }
  double best = 0;
  for (std::size_t i = 0; i < dirs.size(); ++i) {
    for (std::size_t j = i + 1; j < dirs.size(); ++j) {
      best = std::max(best, dirs[i].cross(dirs[j]).norm());
    }
  }
  if (best < std::sin(10 * kDeg)) {
    throw HandEyeError(
        "rotation from translations: the flange translations span less than 2 "
        "directions (need moves along at least two non-parallel axes)");
  }
  // H = Σ b aᵀ; R maximising Σ aᵀ R b is V D Uᵀ from H = U S Vᵀ.
  Eigen::JacobiSVD<Matrix3d> svd(H, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Matrix3d D = Matrix3d::Identity();
  D(2, 2) = (svd.matrixV() * svd.matrixU().transpose()).determinant() < 0 ? -1 : 1;
  return svd.matrixV() * D * svd.matrixU().transpose();
}

Pose3 hand_eye_opencv(const std::vector<Pose3>& Tbf, const std::vector<Pose3>& Tcp,
                      HandEyeMethod method) {
  std::vector<cv::Mat> Rg, tg, Rc, tc;
  to_cv(Tbf, Rg, tg);
  to_cv(Tcp, Rc, tc);
  cv::HandEyeCalibrationMethod m = cv::CALIB_HAND_EYE_TSAI;
  switch (method) {
    case HandEyeMethod::kTsai:
      m = cv::CALIB_HAND_EYE_TSAI;
      break;
    case HandEyeMethod::kPark:
      m = cv::CALIB_HAND_EYE_PARK;
      break;
    case HandEyeMethod::kHoraud:
      m = cv::CALIB_HAND_EYE_HORAUD;
      break;
    case HandEyeMethod::kAndreff:
      m = cv::CALIB_HAND_EYE_ANDREFF;
      break;
    case HandEyeMethod::kDaniilidis:
      m = cv::CALIB_HAND_EYE_DANIILIDIS;
      break;
  }
  cv::Mat R, t;
  cv::calibrateHandEye(Rg, tg, Rc, tc, R, t, m);
  Matrix3d Re;
  Vector3d te;
  cv::Mat R64, t64;
  R.convertTo(R64, CV_64F);
  t.convertTo(t64, CV_64F);
  cv::cv2eigen(R64, Re);
  cv::cv2eigen(t64, te);
  return make_pose(Re, te);
}

std::pair<Pose3, Pose3> robot_world_hand_eye_opencv(const std::vector<Pose3>& Tbf,
                                                    const std::vector<Pose3>& Tcp) {
  // OpenCV: A X = Z B with A = cTw (T_camera_pattern), B = gTb (T_flange_base);
  // outputs wTb (T_pattern_base) and cTg (T_camera_flange).
  std::vector<Pose3> Tfb;
  for (const auto& T : Tbf) Tfb.push_back(T.inverse());
  std::vector<cv::Mat> Rw, tw, Rb, tb;
  to_cv(Tcp, Rw, tw);
  to_cv(Tfb, Rb, tb);
  cv::Mat R_base2world, t_base2world, R_gripper2cam, t_gripper2cam;
  cv::calibrateRobotWorldHandEye(Rw, tw, Rb, tb, R_base2world, t_base2world, R_gripper2cam,
                                 t_gripper2cam, cv::CALIB_ROBOT_WORLD_HAND_EYE_SHAH);
  auto pose = [](const cv::Mat& R, const cv::Mat& t) {
    Matrix3d Re;
    Vector3d te;
    cv::Mat R64, t64;
    R.convertTo(R64, CV_64F);
    t.convertTo(t64, CV_64F);
    cv::cv2eigen(R64, Re);
    cv::cv2eigen(t64, te);
    return make_pose(Re, te);
  };
  const Pose3 T_pattern_base = pose(R_base2world, t_base2world);
  const Pose3 T_camera_flange = pose(R_gripper2cam, t_gripper2cam);
  return {T_camera_flange.inverse(), T_pattern_base.inverse()};
}

Pose3 average_base_pattern(const std::vector<Pose3>& Tbf, const std::vector<Pose3>& Tcp,
                           const Pose3& X) {
  Matrix3d Rs = Matrix3d::Zero();
  Vector3d ts = Vector3d::Zero();
  for (std::size_t i = 0; i < Tbf.size(); ++i) {
    const Pose3 Y = Tbf[i] * X * Tcp[i];
    Rs += Y.linear();
    ts += Y.translation();
  }
  return make_pose(project_to_so3(Rs),
                   ts / static_cast<double>(std::max<std::size_t>(1, Tbf.size())));
}

std::optional<Pose3> pattern_pose(const std::vector<Vector2d>& corners,
                                  const std::vector<Vector3d>& points,
                                  const geometry::CameraIntrinsics& K) {
  if (corners.size() != points.size() || corners.size() < 4) return std::nullopt;
  std::vector<cv::Point3d> obj;
  std::vector<cv::Point2d> img;
  for (std::size_t i = 0; i < points.size(); ++i) {
    obj.emplace_back(points[i].x(), points[i].y(), points[i].z());
    img.emplace_back(corners[i].x(), corners[i].y());
  }
  const cv::Matx33d Km(K.fx, 0, K.cx, 0, K.fy, K.cy, 0, 0, 1);
  const auto& d = K.distortion;
  const std::vector<double> dist{d.k1, d.k2, d.p1, d.p2, d.k3};
  cv::Mat rvec, tvec;
  // IPPE for a planar target gives the start, the iterative LM refines it.
  std::vector<cv::Mat> rv, tv;
  bool ok = false;
  try {
    ok = cv::solvePnP(obj, img, Km, dist, rvec, tvec, false, cv::SOLVEPNP_IPPE);
    if (ok) ok = cv::solvePnP(obj, img, Km, dist, rvec, tvec, true, cv::SOLVEPNP_ITERATIVE);
  } catch (const cv::Exception&) {
    return std::nullopt;
  }
  if (!ok) return std::nullopt;
  cv::Mat Rm;
  cv::Rodrigues(rvec, Rm);
  Matrix3d R;
  Vector3d t;
  cv::cv2eigen(Rm, R);
  cv::cv2eigen(tvec, t);
  if (!R.allFinite() || !t.allFinite() || t.z() <= 0) return std::nullopt;
  return make_pose(R, t);
}

// ---------------------------------------------------------------------------------------------
// Joint refinement (Levenberg–Marquardt, IRLS robust weights, central-difference Jacobian).

RefineResult refine_hand_eye(const RefineInput& in, const geometry::CameraIntrinsics& K0,
                             const Pose3& X0, const Pose3& Y0, const RefineOptions& o) {
  const std::size_t ns = in.T_base_flange.size();
  const std::size_t np = in.pattern_points.size();
  for (const auto& c : in.corners) {
    if (c.size() != np) throw HandEyeError("refine: every sample needs all pattern points");
  }
  if (in.corners.size() != ns || ns == 0) throw HandEyeError("refine: no samples");
  // Parameters: δX (rotation, translation), δY (rotation, translation) — 12; then the pattern
  // scale s (if refined; pattern points s · p, about the pattern origin); then the intrinsics.
  const int i_scale = 12;
  const int i_k = o.refine_pattern_scale ? 13 : 12;
  const int n_par = i_k + (o.refine_intrinsics ? 9 : 0);
  const std::size_t m = 2 * ns * np;
  std::vector<Pose3> T_flange_base(ns);
  for (std::size_t i = 0; i < ns; ++i) T_flange_base[i] = in.T_base_flange[i].inverse();

  struct State {
    Pose3 X, Y;
    KBlock k;
    double scale = 1.0;
  };
  auto apply = [&](const State& s, const Eigen::VectorXd& d) {
    State r = s;
    r.X.linear() = s.X.linear() * exp_so3(d.segment<3>(0));
    r.X.translation() = s.X.translation() + d.segment<3>(3);
    r.Y.linear() = s.Y.linear() * exp_so3(d.segment<3>(6));
    r.Y.translation() = s.Y.translation() + d.segment<3>(9);
    if (o.refine_pattern_scale) r.scale += d[i_scale];
    if (o.refine_intrinsics) {
      for (int i = 0; i < 9; ++i) r.k[static_cast<std::size_t>(i)] += d[i_k + i];
    }
    return r;
  };
  auto residuals = [&](const State& s, Eigen::VectorXd& r) {
    r.resize(static_cast<Eigen::Index>(m));
    const Pose3 Xi = s.X.inverse();
    for (std::size_t i = 0; i < ns; ++i) {
      const Pose3 T_camera_pattern = Xi * T_flange_base[i] * s.Y;
      for (std::size_t j = 0; j < np; ++j) {
        const Vector3d p = T_camera_pattern * (s.scale * in.pattern_points[j]);
        const Vector2d e =
            p.z() > 1e-9 ? Vector2d(project(s.k, p) - in.corners[i][j]) : Vector2d(1e3, 1e3);
        r.segment<2>(static_cast<Eigen::Index>(2 * (i * np + j))) = e;
      }
    }
  };
  const double c = o.loss_scale_px;
  auto weight = [&](double e) {
    switch (o.loss) {
      case RobustLoss::kNone:
        return 1.0;
      case RobustLoss::kHuber:
        return e <= c ? 1.0 : c / e;
      case RobustLoss::kCauchy:
        return 1.0 / (1.0 + (e / c) * (e / c));
    }
    return 1.0;
  };
  auto rho = [&](double e) {
    switch (o.loss) {
      case RobustLoss::kNone:
        return 0.5 * e * e;
      case RobustLoss::kHuber:
        return e <= c ? 0.5 * e * e : c * (e - 0.5 * c);
      case RobustLoss::kCauchy:
        return 0.5 * c * c * std::log1p((e / c) * (e / c));
    }
    return 0.5 * e * e;
  };
  auto cost = [&](const Eigen::VectorXd& r) {
    double s = 0;
    for (Eigen::Index i = 0; i < r.size(); i += 2) s += rho(r.segment<2>(i).norm());
    return s;
  };

  State s{X0, Y0, to_block(K0), 1.0};
  Eigen::VectorXd r, r_try, rp, rm;
  residuals(s, r);
  double f = cost(r);
  double lambda = 1e-3;
  Eigen::MatrixXd J(static_cast<Eigen::Index>(m), n_par);
  Eigen::VectorXd w(static_cast<Eigen::Index>(m));
  RefineResult out;
  auto jacobian = [&](const State& st) {
    for (int p = 0; p < n_par; ++p) {
      const double h = p < i_k ? 1e-6 : (p < i_k + 4 ? 1e-4 : 1e-7);
      Eigen::VectorXd d = Eigen::VectorXd::Zero(n_par);
      d[p] = h;
      residuals(apply(st, d), rp);
      d[p] = -h;
      residuals(apply(st, d), rm);
      J.col(p) = (rp - rm) / (2 * h);
    }
  };
  auto weights = [&](const Eigen::VectorXd& rr) {
    for (Eigen::Index i = 0; i < rr.size(); i += 2) {
      const double wi = weight(rr.segment<2>(i).norm());
      w[i] = w[i + 1] = wi;
    }
  };
  int it = 0;
  for (; it < o.max_iterations; ++it) {
    jacobian(s);
    weights(r);
    const Eigen::MatrixXd H = J.transpose() * w.asDiagonal() * J;
    const Eigen::VectorXd g = J.transpose() * (w.asDiagonal() * r);
    bool improved = false;
    double step_norm = 0;
    for (int tries = 0; tries < 12; ++tries) {
      Eigen::MatrixXd A = H;
      A.diagonal() += lambda * H.diagonal().cwiseMax(1e-12);
      const Eigen::VectorXd d = -A.ldlt().solve(g);
      if (!d.allFinite()) {
        lambda *= 10;
        continue;
      }
      const State s_try = apply(s, d);
      residuals(s_try, r_try);
      const double f_try = cost(r_try);
      if (f_try < f) {
        const double rel = (f - f_try) / std::max(f, 1e-300);
        s = s_try;
        r = r_try;
        f = f_try;
        lambda = std::max(lambda / 10, 1e-12);
        improved = true;
        step_norm = d.norm();
        if (rel < 1e-15 || step_norm < 1e-13) {
          out.converged = true;
        }
        break;
      }
      lambda *= 10;
    }
    if (!improved || out.converged || f < 1e-28) {
      out.converged = true;
      break;
    }
  }
  out.iterations = it + 1;
  // Uncertainty: cov = σ² (Jᵀ W J)⁻¹, σ² = Σ w e² / (m − n).
  jacobian(s);
  weights(r);
  const Eigen::MatrixXd H = J.transpose() * w.asDiagonal() * J;
  const double dof = std::max<double>(1.0, static_cast<double>(m) - n_par);
  const double sigma2 = r.dot(w.asDiagonal() * r) / dof;
  const Eigen::MatrixXd cov = sigma2 * H.completeOrthogonalDecomposition().pseudoInverse();
  for (int a = 0; a < 3; ++a) {
    out.sigma_flange_camera.rotation_deg[a] = std::sqrt(std::max(0.0, cov(a, a))) / kDeg;
    out.sigma_flange_camera.translation_mm[a] = std::sqrt(std::max(0.0, cov(3 + a, 3 + a))) * 1e3;
    out.sigma_base_pattern.rotation_deg[a] = std::sqrt(std::max(0.0, cov(6 + a, 6 + a))) / kDeg;
    out.sigma_base_pattern.translation_mm[a] = std::sqrt(std::max(0.0, cov(9 + a, 9 + a))) * 1e3;
  }
  if (o.refine_pattern_scale) out.sigma_pattern_scale = std::sqrt(std::max(0.0, cov(12, 12)));
  out.T_flange_camera = s.X;
  out.T_base_pattern = s.Y;
  out.intrinsics = from_block(s.k, K0);
  out.pattern_scale = s.scale;
  double total = 0;
  for (std::size_t i = 0; i < ns; ++i) {
    double sum = 0, mx = 0;
    for (std::size_t j = 0; j < np; ++j) {
      const double e = r.segment<2>(static_cast<Eigen::Index>(2 * (i * np + j))).norm();
      sum += e * e;
      mx = std::max(mx, e);
      if (o.loss != RobustLoss::kNone && e > o.loss_scale_px) ++out.downweighted_corners;
    }
    total += sum;
    out.sample_rms_px.push_back(std::sqrt(sum / static_cast<double>(np)));
    out.sample_max_px.push_back(mx);
  }
  out.rms_px = std::sqrt(total / static_cast<double>(ns * np));
  out.rms_per_coordinate_px = std::sqrt(total / std::max(1.0, static_cast<double>(m) - n_par));
  // Inlier corners and outlier views, reported with their criteria (see HandEyeResult).
  std::vector<double> norms(ns * np);
  for (std::size_t k = 0; k < ns * np; ++k)
    norms[k] = r.segment<2>(static_cast<Eigen::Index>(2 * k)).norm();
  out.inlier_threshold_px = 3.0 * median_of(norms) / std::sqrt(2.0 * std::log(2.0));
  double inlier_sum = 0;
  for (double e : norms) {
    if (e > out.inlier_threshold_px) continue;
    inlier_sum += e * e;
    ++out.inlier_corners;
  }
  out.rms_inliers_px = std::sqrt(inlier_sum / std::max(1, out.inlier_corners));
  const double view_median = median_of(out.sample_rms_px);
  std::vector<double> deviation;
  for (double v : out.sample_rms_px) deviation.push_back(std::abs(v - view_median));
  out.outlier_view_threshold_px = view_median + 3.0 * 1.4826 * median_of(deviation);
  for (double v : out.sample_rms_px) out.outlier_view.push_back(v > out.outlier_view_threshold_px);
  return out;
}

// ---------------------------------------------------------------------------------------------
// The whole procedure.

HandEyeResult calibrate_hand_eye(const std::vector<HandEyeSample>& samples,
                                 const geometry::PinholeCamera& camera, const HandEyeOptions& o) {
  if (auto e = o.pattern.validate(); !e.empty()) {
    std::string m = "hand-eye: invalid pattern:";
    for (const auto& s : e) m += "\n  " + s;
    throw HandEyeError(m);
  }
  const auto K = camera.intrinsics();
  const auto points = o.pattern.points();
  const std::size_t np = points.size();
  // 1. Pattern found? Per-sample checks.
  std::vector<std::string> errors;
  for (const auto& s : samples) {
    if (s.id.empty()) errors.push_back("a sample has no id");
    if (s.corners.empty()) {
      errors.push_back("sample '" + s.id + "': pattern not found in the image (" +
                       std::to_string(o.pattern.cols) + "×" + std::to_string(o.pattern.rows) + " " +
                       to_string(o.pattern.kind) +
                       "); drop the sample or check the pattern size and lighting");
    } else if (s.corners.size() != np) {
      errors.push_back("sample '" + s.id + "': " + std::to_string(s.corners.size()) +
                       " corners, the pattern has " + std::to_string(np));
    } else {
      for (const auto& c : s.corners) {
        if (!c.allFinite()) {
          errors.push_back("sample '" + s.id + "': non-finite corner coordinates");
          break;
        }
      }
    }
  }
  if (!errors.empty()) {
    std::string m = "hand-eye input rejected:";
    for (const auto& e : errors) m += "\n  " + e;
    throw HandEyeError(m);
  }
  std::vector<std::string> ids;
  std::vector<Pose3> Tbf;
  for (const auto& s : samples) {
    ids.push_back(s.id);
    Tbf.push_back(s.T_base_flange);
  }
  // Stale poses: same pose, different image (checked before the duplicate test reports it).
  for (std::size_t i = 0; i < samples.size(); ++i) {
    for (std::size_t j = i + 1; j < samples.size(); ++j) {
      if (!Tbf[i].matrix().allFinite() || !Tbf[j].matrix().allFinite()) continue;
      if (geometry::translation_distance(Tbf[i], Tbf[j]) < o.checks.duplicate_translation_m &&
          geometry::rotation_angle_between(Tbf[i], Tbf[j]) <
              o.checks.duplicate_rotation_deg * kDeg) {
        double moved = 0;
        for (std::size_t k = 0; k < np; ++k) {
          moved = std::max(moved, (samples[i].corners[k] - samples[j].corners[k]).norm());
        }
        if (moved > o.checks.stale_image_px) {
          std::ostringstream s;
          s.precision(3);
          s << "hand-eye input rejected:\n  samples '" << ids[i] << "' and '" << ids[j]
            << "' report the same robot pose but the pattern moved " << moved
            << " px between their images: the pose of one is stale (read before the robot "
               "arrived, or not refreshed); re-read the poses after the robot has settled";
          throw HandEyeError(s.str());
        }
      }
    }
  }
  check_pose_samples(ids, Tbf, o.checks);  // rejects non-orthonormal rotations …
  for (auto& T : Tbf) T.linear() = project_to_so3(T.linear());  // … and removes rounding

  // 2. Pattern poses, both orderings for a chessboard.
  const std::size_t n = samples.size();
  std::vector<std::vector<Vector2d>> corners(n), reversed(n);
  std::vector<Pose3> Tcp(n), Tcp_rev(n);
  for (std::size_t i = 0; i < n; ++i) {
    corners[i] = samples[i].corners;
    reversed[i].assign(corners[i].rbegin(), corners[i].rend());
    auto p = pattern_pose(corners[i], points, K);
    if (!p) {
      throw HandEyeError("hand-eye input rejected:\n  sample '" + ids[i] +
                         "': the pattern pose cannot be computed from its corners (PnP failed)");
    }
    Tcp[i] = *p;
    if (o.fix_corner_order && o.pattern.kind == PatternKind::kChessboard) {
      auto q = pattern_pose(reversed[i], points, K);
      Tcp_rev[i] = q ? *q : *p;
    }
  }
  std::vector<bool> flipped(n, false);
  if (o.fix_corner_order && o.pattern.kind == PatternKind::kChessboard) {
    // The rotation angle of A_ij equals that of B_ij; decide each sample's ordering against all
    // samples decided before it.
    for (std::size_t j = 1; j < n; ++j) {
      double cost_keep = 0, cost_flip = 0;
      for (std::size_t i = 0; i < j; ++i) {
        const double a = geometry::rotation_angle_between(Tbf[i], Tbf[j]);
        const Pose3& Ti = flipped[i] ? Tcp_rev[i] : Tcp[i];
        cost_keep += std::abs(a - geometry::rotation_angle_between(Ti, Tcp[j]));
        cost_flip += std::abs(a - geometry::rotation_angle_between(Ti, Tcp_rev[j]));
      }
      flipped[j] = cost_flip < cost_keep;
    }
    // Keep the majority's ordering.
    const auto nflip = std::count(flipped.begin(), flipped.end(), true);
    if (2 * nflip > static_cast<long>(n)) {
      for (std::size_t i = 0; i < n; ++i) flipped[i] = !flipped[i];
    }
    for (std::size_t i = 0; i < n; ++i) {
      if (flipped[i]) {
        std::swap(corners[i], reversed[i]);
        std::swap(Tcp[i], Tcp_rev[i]);
      }
    }
  }

  // 3. Convention by the closed-form residual.
  const KBlock kb = to_block(K);
  auto closed_rms = [&](const std::vector<Pose3>& T, HandEyeMethod method, Pose3& X, Pose3& Y) {
    X = method == HandEyeMethod::kTsai ? hand_eye_tsai(T, Tcp) : hand_eye_park(T, Tcp);
    Y = average_base_pattern(T, Tcp, X);
    const double rms = reprojection_rms(T, corners, points, kb, X, Y);
    return std::isfinite(rms) ? rms : std::numeric_limits<double>::infinity();
  };
  std::vector<Pose3> Tinv(n);
  for (std::size_t i = 0; i < n; ++i) Tinv[i] = Tbf[i].inverse();
  const HandEyeMethod seed_own =
      o.method == HandEyeMethod::kTsai ? HandEyeMethod::kTsai : HandEyeMethod::kPark;
  HandEyeResult res;
  Pose3 Xg, Yg, Xi, Yi;
  res.rms_as_given_px = o.convention == PoseConvention::kInverted
                            ? std::numeric_limits<double>::infinity()
                            : closed_rms(Tbf, seed_own, Xg, Yg);
  res.rms_inverted_px = o.convention == PoseConvention::kAsGiven
                            ? std::numeric_limits<double>::infinity()
                            : closed_rms(Tinv, seed_own, Xi, Yi);
  res.poses_inverted = res.rms_inverted_px < res.rms_as_given_px;
  const std::vector<Pose3>& T = res.poses_inverted ? Tinv : Tbf;
  const double best = std::min(res.rms_as_given_px, res.rms_inverted_px);
  if (!(best <= o.checks.max_closed_form_rms_px)) {
    std::ostringstream s;
    s.precision(4);
    s << "hand-eye: no reading of the robot poses fits the images (closed-form reprojection RMS "
      << res.rms_as_given_px << " px as T_base_flange, " << res.rms_inverted_px
      << " px as its inverse; limit " << o.checks.max_closed_form_rms_px << " px).";
    for (double scale : {1e-3, 1e3}) {
      double r = std::numeric_limits<double>::infinity();
      for (const auto* reading : {&Tbf, &Tinv}) {
        std::vector<Pose3> Ts = *reading;
        for (auto& p : Ts) p.translation() *= scale;
        Pose3 Xs, Ys;
        try {
          r = std::min(r, closed_rms(Ts, seed_own, Xs, Ys));
        } catch (const HandEyeError&) {
        }
      }
      if (r < o.checks.max_closed_form_rms_px) {
        s << " With the translations multiplied by " << scale << " the RMS is " << r
          << " px: the poses are probably in " << (scale < 1 ? "millimetres" : "kilometres")
          << ", not metres (give the pose unit, e.g. --pose-units mm).";
      }
    }
    s << " Check the pose unit (m), the quaternion order (w, x, y, z), the intrinsics and the "
         "pattern size.";
    throw HandEyeError(s.str());
  }

  // 4. Closed forms.
  for (auto [name, X] : {std::pair<const char*, Pose3>{"tsai", hand_eye_tsai(T, Tcp)},
                         std::pair<const char*, Pose3>{"park", hand_eye_park(T, Tcp)}}) {
    const Pose3 Y = average_base_pattern(T, Tcp, X);
    res.closed_forms.push_back({name, X, reprojection_rms(T, corners, points, kb, X, Y)});
  }
  for (auto m : {HandEyeMethod::kTsai, HandEyeMethod::kPark, HandEyeMethod::kHoraud,
                 HandEyeMethod::kAndreff, HandEyeMethod::kDaniilidis}) {
    const Pose3 X = hand_eye_opencv(T, Tcp, m);
    if (!X.matrix().allFinite()) continue;
    const Pose3 Y = average_base_pattern(T, Tcp, X);
    res.closed_forms.push_back(
        {std::string("opencv-") + to_string(m), X, reprojection_rms(T, corners, points, kb, X, Y)});
  }
  Pose3 X0 = hand_eye_park(T, Tcp);
  if (o.method == HandEyeMethod::kTsai) {
    X0 = hand_eye_tsai(T, Tcp);
  } else if (o.method != HandEyeMethod::kPark) {
    X0 = hand_eye_opencv(T, Tcp, o.method);
  }
  Pose3 Y0 = average_base_pattern(T, Tcp, X0);
  res.closed_form_rms_px = reprojection_rms(T, corners, points, kb, X0, Y0);
  res.T_flange_camera = X0;
  res.T_base_pattern = Y0;
  res.intrinsics = K;
  for (std::size_t i = 0; i < n; ++i) {
    res.residuals.push_back({ids[i], 0, 0, flipped[i]});
    res.flipped_samples += flipped[i] ? 1 : 0;
  }

  res.corners_used = static_cast<int>(n * np);
  res.T_base_flange = T;
  res.T_camera_pattern = Tcp;
  res.corners = corners;

  // 5. Refinement.
  if (o.refine) {
    RefineInput in{T, corners, points};
    const RefineResult rr = refine_hand_eye(in, K, X0, Y0, o.refinement);
    res.T_flange_camera = rr.T_flange_camera;
    res.T_base_pattern = rr.T_base_pattern;
    res.intrinsics = rr.intrinsics;
    res.rms_px = rr.rms_px;
    res.rms_per_coordinate_px = rr.rms_per_coordinate_px;
    res.sigma_flange_camera = rr.sigma_flange_camera;
    res.sigma_base_pattern = rr.sigma_base_pattern;
    res.iterations = rr.iterations;
    res.converged = rr.converged;
    res.pattern_scale = rr.pattern_scale;
    res.sigma_pattern_scale = rr.sigma_pattern_scale;
    res.downweighted_corners = rr.downweighted_corners;
    res.inlier_threshold_px = rr.inlier_threshold_px;
    res.rms_inliers_px = rr.rms_inliers_px;
    res.inlier_corners = rr.inlier_corners;
    res.outlier_view_threshold_px = rr.outlier_view_threshold_px;
    for (std::size_t i = 0; i < n; ++i) {
      res.residuals[i].rms_px = rr.sample_rms_px[i];
      res.residuals[i].max_px = rr.sample_max_px[i];
      res.residuals[i].outlier_view = rr.outlier_view[i];
      res.outlier_views += rr.outlier_view[i] ? 1 : 0;
    }
  } else {
    res.rms_px = res.closed_form_rms_px;
    res.rms_per_coordinate_px =
        res.rms_px * std::sqrt(static_cast<double>(n * np) / std::max(1.0, 2.0 * n * np - 12));
  }
  return res;
}

}  // namespace cfrp::calib
