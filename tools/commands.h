// Subcommands of the cfrp-inspect CLI. Each registers itself on the CLI11 app; the callbacks
// throw cfrp::tools::UsageError for bad arguments (exit code 2) and other exceptions for
// failures (exit code 1), caught in main().
#pragma once

#include <CLI/CLI.hpp>
#include <stdexcept>

namespace cfrp::tools {

class UsageError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

void add_sim_commands(CLI::App& app);
void add_sim_cell_command(CLI::App& sim);  // sim_cell.cc: `sim cell` (the live cell)
void add_eval_commands(CLI::App& app);
void add_eval_sync_command(CLI::App& eval);  // eval_sync.cc: `eval sync` (drivers + synchronizer)
void add_report_commands(CLI::App& app);  // report_commands.cc: exports of a stored scan
void add_thermo_commands(CLI::App& app);  // eval_thermo.cc: `eval thermo` (after add_eval_commands)
void add_view_command(CLI::App& app);  // view_command.cc: `view` (live DDS subscriber)
void add_eval_daemon_command(CLI::App& app);  // eval_daemon.cc: `eval daemon` (after eval)
void add_eval_map_command(CLI::App& app);  // eval_map.cc: `eval map` (after eval)

}  // namespace cfrp::tools
