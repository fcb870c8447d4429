// The first two keys of every calibration file: `format = "<name>"` and `version = <n>`, read
// strictly (missing or different values are reported in the document) and written.
// Private to calib/.
#pragma once

#include <ostream>
#include <string>

#include "config/table.h"

namespace cfrp::calib::internal {

inline void read_file_header(const config::Table& root, const char* format, int version) {
  if (root.require("format")) {
    std::string value;
    root.get("format", value);
    root.check(value == format, "format", std::string("must be \"") + format + "\"");
  }
  if (root.require("version")) {
    int value = 0;
    root.get("version", value);
    root.check(value == version, "version",
               "unsupported version (this build reads version " + std::to_string(version) + ")");
  }
}

inline void write_file_header(std::ostream& out, const char* format, int version) {
  out << "format = \"" << format << "\"\nversion = " << version << "\n";
}

}  // namespace cfrp::calib::internal
