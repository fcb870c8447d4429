// cfrp-inspectd: the inspection service of one work-cell (daemon/service.h; docs/operations.md).
//   cfrp-inspectd --config FILE [--scan PART] [--auto-stop-idle-s S] [--exit-after-scan]
//                 [--pair-log FILE]
//   cfrp-inspectd --check-config FILE      validate and exit (0 valid, 2 invalid)
#include <CLI/CLI.hpp>
#include <cstdio>
#include <exception>

#include "config/config_error.h"
#include "daemon/daemon_config.h"
#include "daemon/service.h"
#include "thermo/image_memory.h"

int main(int argc, char** argv) {
  cfrp::thermo::keep_image_buffers();  // freed image buffers serve the next image
  CLI::App app{"cfrp-inspectd: CFRP inspection service (fibre mapping) of one robot work-cell"};
  std::string config_path = "/etc/cfrp-inspect/cfrp-inspect.toml";
  std::string check;
  cfrp::daemon::ServiceOptions options;
  app.add_option("--config", config_path, "configuration file")->capture_default_str();
  app.add_option("--check-config", check, "validate FILE completely and exit");
  app.add_option("--scan", options.scan_on_start, "start a scan of this configured part at once");
  app.add_option("--auto-stop-idle-s", options.auto_stop_idle_s,
                 "finish a scan after this many seconds without a paired frame (0: never)");
  app.add_flag("--exit-after-scan", options.exit_after_scan, "stop when the first scan is done");
  app.add_option("--pair-log", options.pair_log,
                 "diagnostics: append every frame's pairing outcome and pose to FILE (CSV)");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  }
  try {
    if (!check.empty()) {
      const auto c = cfrp::daemon::load_daemon_config(check);
      std::printf("%s: valid (cell %s, %zu part(s))\n", check.c_str(), c.cell.c_str(),
                  c.parts.size());
      return 0;
    }
    options.config_path = config_path;
    cfrp::daemon::Service service(cfrp::daemon::load_daemon_config(config_path), options);
    return service.run();
  } catch (const cfrp::config::ConfigError& e) {
    std::fprintf(stderr, "cfrp-inspectd: configuration error:\n%s\n", e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "cfrp-inspectd: %s\n", e.what());
    return 1;
  }
}
