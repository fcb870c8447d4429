// Entry points of cfrp-bench subcommands. Each parses its own arguments (argv[0] is the
// subcommand name), prints a table to stdout, writes JSON where --json FILE is given, and returns
// the process exit code (2 for usage errors).
#pragma once

#include <string>
#include <utility>
#include <vector>

namespace cfrp::bench {

int run_render(int argc, char** argv);     // render_bench.cc: simulator render throughput
int run_projector(int argc, char** argv);  // projector_bench.cc: SurfaceProjector backends
int run_register(int argc, char** argv);   // register_bench.cc: registration + fibre pipeline
int run_fusion(int argc, char** argv);     // fusion_bench.cc: FusionMap insertion and streaming
int run_ppt(int argc, char** argv);        // thermo_bench.cc: PPT phase of an IR sequence
int run_thermo_seg(int argc, char** argv); // thermo_bench.cc: segmentation + comparison + areas

// "model name" of the CPU from /proc/cpuinfo, for the JSON records.
const char* cpu_name();

// Shared option parsing: "a,b,c" → {"a", "b", "c"} (empty items dropped), and "WxH,WxH" →
// resolutions (each side ≥ min_side). parse_resolutions prints "cfrp-bench BENCH: bad
// resolution …" and returns false on a bad entry.
std::vector<std::string> split_list(const std::string& s);
bool parse_resolutions(const std::string& list, int min_side, const char* bench,
                       std::vector<std::pair<int, int>>& out);

}  // namespace cfrp::bench
