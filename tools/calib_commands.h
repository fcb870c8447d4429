// The `calib` subcommands of cfrp-inspect (calib_commands.cc) and `eval calib` (eval_calib.cc).
#pragma once

#include <CLI/CLI.hpp>

namespace cfrp::tools {

// Registers `calib intrinsics|hand-eye|auto|part-frame` and `eval calib` (on the existing
// "eval" subcommand, so call it after add_eval_commands).
void add_calib_commands(CLI::App& app);
void add_calib_auto_command(CLI::App& calib);        // eval_calib.cc
void add_calib_part_frame_command(CLI::App& calib);  // calib_commands.cc
void add_eval_calib_command(CLI::App& eval);         // eval_calib.cc

}  // namespace cfrp::tools
