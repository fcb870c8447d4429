// cfrp-bench: benchmarks with JSON output; peers are measured in the same run.
#include <cstdio>
#include <cstring>
#include <fstream>
#include <sstream>
#include <string>

#include "bench/benches.h"
#include "thermo/image_memory.h"

namespace cfrp::bench {

const char* cpu_name() {
  static const std::string name = [] {
    std::ifstream in("/proc/cpuinfo");
    std::string line;
    while (std::getline(in, line)) {
      if (line.rfind("model name", 0) == 0) {
        const auto colon = line.find(':');
        if (colon != std::string::npos) return line.substr(colon + 2);
      }
    }
    return std::string("unknown");
  }();
  return name.c_str();
}

std::vector<std::string> split_list(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ',')) {
    if (!item.empty()) out.push_back(item);
  }
  return out;
}

bool parse_resolutions(const std::string& list, int min_side, const char* bench,
                       std::vector<std::pair<int, int>>& out) {
  for (const auto& r : split_list(list)) {
    int w = 0, h = 0;
    if (std::sscanf(r.c_str(), "%dx%d", &w, &h) != 2 || w < min_side || h < min_side) {
      std::fprintf(stderr, "cfrp-bench %s: bad resolution '%s' (want WxH, sides ≥ %d)\n", bench,
                   r.c_str(), min_side);
      return false;
    }
    out.emplace_back(w, h);
  }
  return true;
}

}  // namespace cfrp::bench

namespace {

struct Command {
  const char* name;
  int (*run)(int, char**);
  const char* help;
};

constexpr Command kCommands[] = {
    {"render", cfrp::bench::run_render, "simulator render throughput (frames/s)"},
    {"projector", cfrp::bench::run_projector, "surface projector backends (fps per part)"},
    {"register", cfrp::bench::run_register, "registration + estimation + mapping (sets/s)"},
    {"fusion", cfrp::bench::run_fusion, "fusion map insertions/s, bytes/voxel, 1e9 stream"},
    {"ppt", cfrp::bench::run_ppt, "PPT phase of a 1500-frame IR sequence (s/sequence)"},
    {"thermo-seg", cfrp::bench::run_thermo_seg, "glue segmentation + comparison + areas (ms)"},
};

void usage() {
  std::fprintf(stderr, "usage: cfrp-bench COMMAND [options]   (COMMAND --help for its options)\n");
  for (const auto& c : kCommands) std::fprintf(stderr, "  %-10s %s\n", c.name, c.help);
}

}  // namespace

int main(int argc, char** argv) {
  cfrp::thermo::keep_image_buffers();  // as the daemon does (thermo/image_memory.h)
  if (argc < 2 || std::strcmp(argv[1], "--help") == 0 || std::strcmp(argv[1], "-h") == 0) {
    usage();
    return argc < 2 ? 2 : 0;
  }
  for (const auto& c : kCommands) {
    if (std::strcmp(argv[1], c.name) == 0) return c.run(argc - 1, argv + 1);
  }
  std::fprintf(stderr, "cfrp-bench: unknown command '%s'\n", argv[1]);
  usage();
  return 2;
}
