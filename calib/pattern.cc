#include "calib/pattern.h"

#include <algorithm>
#include <cmath>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

namespace cfrp::calib {

std::vector<std::string> PatternSpec::validate() const {
  std::vector<std::string> e;
  if (cols < 2 || cols > 100)
    e.push_back("pattern cols must be in 2…100 (got " + std::to_string(cols) + ")");
  if (rows < 2 || rows > 100)
    e.push_back("pattern rows must be in 2…100 (got " + std::to_string(rows) + ")");
  if (!(spacing_m > 1e-4 && spacing_m < 1.0))
    e.push_back("pattern spacing must be in (0.1 mm, 1 m) (got " + std::to_string(spacing_m) +
                " m; give it in metres)");
  if (kind == PatternKind::kAsymmetricCircles && rows < 3)
    e.push_back("an asymmetric circle grid needs at least 3 rows");
  return e;
}

std::vector<Eigen::Vector3d> PatternSpec::points() const {
  std::vector<Eigen::Vector3d> p;
  p.reserve(static_cast<std::size_t>(point_count()));
  for (int r = 0; r < rows; ++r) {
    for (int c = 0; c < cols; ++c) {
      const double x =
          kind == PatternKind::kChessboard ? c * spacing_m : (2 * c + r % 2) * spacing_m;
      p.emplace_back(x, r * spacing_m, 0.0);
    }
  }
  return p;
}

PatternKind parse_pattern_kind(const std::string& name) {
  if (name == "chessboard" || name == "checkerboard") return PatternKind::kChessboard;
  if (name == "circles" || name == "asymmetric-circles") return PatternKind::kAsymmetricCircles;
  throw std::invalid_argument("unknown pattern '" + name + "' (valid: chessboard, circles)");
}

const char* to_string(PatternKind kind) {
  return kind == PatternKind::kChessboard ? "chessboard" : "circles";
}

std::optional<std::vector<Eigen::Vector2d>> detect_pattern(const cv::Mat& gray,
                                                           const PatternSpec& spec) {
  if (gray.empty() || gray.type() != CV_8UC1) return std::nullopt;
  const cv::Size size(spec.cols, spec.rows);
  std::vector<cv::Point2f> pts;
  bool found = false;
  if (spec.kind == PatternKind::kChessboard) {
    // Global threshold first; then the sector-based detector. Not the adaptive-threshold search
    // of findChessboardCorners: on a partly visible board (every phase-1 direction of the
    // automatic procedure ends with one) it takes seconds (measured 9–12 s on 800 × 400 px)
    // before it gives up, where these two take milliseconds to ~0.1 s.
    found = cv::findChessboardCorners(gray, size, pts,
                                      cv::CALIB_CB_NORMALIZE_IMAGE | cv::CALIB_CB_FAST_CHECK);
    if (!found) {
      found = cv::findChessboardCornersSB(gray, size, pts, cv::CALIB_CB_NORMALIZE_IMAGE);
      // Both orient the board by its square colours, from opposite ends (measured on rendered
      // boards, OpenCV 4.6): reversed, SB's order is findChessboardCorners's.
      std::reverse(pts.begin(), pts.end());
    }
    if (found) {
      cv::cornerSubPix(gray, pts, cv::Size(5, 5), cv::Size(-1, -1),
                       cv::TermCriteria(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 50, 1e-3));
    }
  } else {
    found = cv::findCirclesGrid(gray, size, pts, cv::CALIB_CB_ASYMMETRIC_GRID);
  }
  if (!found || static_cast<int>(pts.size()) != spec.point_count()) return std::nullopt;
  std::vector<Eigen::Vector2d> out;
  out.reserve(pts.size());
  for (const auto& p : pts) out.emplace_back(p.x, p.y);
  return out;
}

}  // namespace cfrp::calib
