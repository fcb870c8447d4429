// cfrp-inspectd's control side: owns the devices, the pipeline, DDS, the store and the scan
// sessions, and runs the control loop (commands, signals, status, watchdog, reload).
//
// Scan sessions: idle → scanning → finalizing → done | failed; a scan found running in the store
// at start-up (the daemon died) is interrupted and can be resumed (RESUME_SCAN: its bricks are
// loaded back and the scan continues) or closed (CLOSE_SCAN). Commands come from the DDS command
// topic; `--scan PART` starts one at start-up; with [service] auto_stop_idle_s > 0 a scan ends by
// itself when no frame has been paired for that long.
//
// Signals: SIGHUP = reload (parse + validate the file off the real-time path; on error keep the
// old config and say why in the log and STATUS=; otherwise apply: logging at once, everything
// else at the next safe point — now when idle, after the scan otherwise — restarting only the
// subsystems whose sections changed); SIGTERM/SIGINT = stop (a running scan is finalised first).
//
// Threading: run() is the control thread; the pipeline has its own threads.
#pragma once

#include <filesystem>
#include <memory>
#include <optional>
#include <string>

#include "daemon/daemon_config.h"

namespace cfrp::daemon {

struct ServiceOptions {
  std::filesystem::path config_path;
  std::string scan_on_start;  // part name; "" = wait for a command
  double auto_stop_idle_s = 0;  // 0: scans end only by command
  bool exit_after_scan = false;  // stop the daemon when the first scan is done (demo, eval)
  std::string pair_log;          // diagnostics: PipelineConfig::pair_log ("" = off)
};

class Service {
 public:
  // Throws config::ConfigError (exit code 2) or std::runtime_error for what makes starting
  // impossible (store locked by another daemon, DDS refused). Missing devices are not errors:
  // the daemon starts, reports them and retries.
  Service(DaemonConfig config, ServiceOptions options);
  ~Service();
  // Runs until SIGTERM/SIGINT (or the first scan ends with exit_after_scan); returns the exit
  // code. Blocks SIGHUP/SIGTERM/SIGINT in the calling thread and reads them with signalfd.
  int run();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace cfrp::daemon
