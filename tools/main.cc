// cfrp-inspect: the command-line tool (simulated work-cell, and later calibration, viewing,
// replay and reports).
#include <cstdio>
#include <exception>

#include "config/config_error.h"
#include "thermo/image_memory.h"
#include "tools/calib_commands.h"
#include "tools/commands.h"

int main(int argc, char** argv) {
  cfrp::thermo::keep_image_buffers();  // as the daemon does (thermo/image_memory.h)
  CLI::App app{"cfrp-inspect: CFRP inspection tools (simulated work-cell, evaluation, reports)"};
  app.require_subcommand(1);
  cfrp::tools::add_sim_commands(app);
  cfrp::tools::add_eval_commands(app);
  cfrp::tools::add_thermo_commands(app);
  cfrp::tools::add_calib_commands(app);
  cfrp::tools::add_report_commands(app);
  cfrp::tools::add_view_command(app);
  cfrp::tools::add_eval_daemon_command(app);
  cfrp::tools::add_eval_map_command(app);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  } catch (const cfrp::config::ConfigError& e) {
    std::fprintf(stderr, "cfrp-inspect: configuration error:\n%s\n", e.what());
    return 2;
  } catch (const cfrp::tools::UsageError& e) {
    std::fprintf(stderr, "cfrp-inspect: %s\n", e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "cfrp-inspect: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
