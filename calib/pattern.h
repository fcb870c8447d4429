// Calibration patterns: their geometry in the pattern frame and their detection in an image.
//
// Pattern frame: origin at the first point, +X along a row (OpenCV's pattern width), +Y along
// the columns, +Z = X × Y (into the board seen from the camera), points at Z = 0, metres.
// Point order is OpenCV's: index = row · cols + col.
//   chessboard          cols × rows inner corners, point (col · s, row · s)
//   asymmetric circles  cols circles per row, rows rows, point ((2 col + row mod 2) · s, row · s)
//                       (s is half the centre distance along a row; OpenCV's sample convention)
//
// Thread-compatible value types and free functions.
#pragma once

#include <Eigen/Core>
#include <optional>
#include <string>
#include <vector>

namespace cv {
class Mat;
}

namespace cfrp::calib {

enum class PatternKind { kChessboard, kAsymmetricCircles };

struct PatternSpec {
  PatternKind kind = PatternKind::kChessboard;
  int cols = 9;             // inner corners / circles per row
  int rows = 6;             // inner corner rows / circle rows
  double spacing_m = 0.02;  // s above

  std::vector<std::string> validate() const;  // every violation, one per line
  int point_count() const { return cols * rows; }
  std::vector<Eigen::Vector3d> points() const;  // pattern frame, m
};

// "chessboard" | "circles" (asymmetric grid); throws std::invalid_argument otherwise.
PatternKind parse_pattern_kind(const std::string& name);
const char* to_string(PatternKind kind);

// Finds the pattern in an 8-bit greyscale image; corners refined to sub-pixel (chessboard:
// findChessboardCorners with a global threshold, else findChessboardCornersSB, then cornerSubPix)
// or blob centres (circles). nullopt when the pattern is not found completely.
std::optional<std::vector<Eigen::Vector2d>> detect_pattern(const cv::Mat& gray,
                                                           const PatternSpec& spec);

}  // namespace cfrp::calib
