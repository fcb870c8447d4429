// `cfrp-inspect eval daemon`: cfrp-inspectd against the live simulated cell on loopback for
// --seconds, observed as an operator would (DDS status/health/map in this process) and from
// /proc (RSS, CPU time of the daemon and of the cell). Writes JSON:
//   fps_in, sets_per_s, frames_in, pairs, sets, dropped {reason: n}, latency_ms {p50, p99} (the
//   daemon's last-second window, median over the run's samples), coverage, peak_rss_mb,
//   rss_growth_after_first_minute (max RSS after 60 s vs RSS at 60 s, fraction), samples [every
//   --sample-s: t, rss_mb, frames_in, pairs, sets, dropped total, voxels, daemon/cell CPU s],
//   cpu_s {daemon, cell}, the daemon's scan report (report.json) and the command lines.
// The cell pre-renders --prerender-s of the scan and serves it looped (poses keep going along
// the path): beyond it the frames no longer match the poses, which costs accuracy, not load.
// The soak of acceptance 6 is `eval daemon --seconds 1800 --json soak.json` (docs/daemon.md).
#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "daemon/dds_bus.h"
#include "daemon/publisher.h"
#include "tools/commands.h"

extern char** environ;

namespace cfrp::tools {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;
using Clock = std::chrono::steady_clock;

std::atomic<bool> g_eval_stop{false};
extern "C" void on_eval_signal(int) { g_eval_stop.store(true); }

struct EvalDaemonArgs {
  double seconds = 120;
  double sample_s = 5;
  std::string part = "three_hills", field = "ud30";
  double speed_mps = 0.1;
  int width = 800, height = 400;
  double prerender_s = 4;
  std::vector<std::string> cell_options;  // passed to `sim cell` (faults)
  std::string out_dir;                    // default: a temp dir
  std::string json_path;
};

pid_t spawn_logged(const std::vector<std::string>& args, const fs::path& log) {
  std::vector<char*> argv;
  for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
  argv.push_back(nullptr);
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_addopen(&fa, 1, log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  posix_spawn_file_actions_adddup2(&fa, 1, 2);
  pid_t pid = -1;
  if (posix_spawn(&pid, args[0].c_str(), &fa, nullptr, argv.data(), environ) != 0)
    throw std::runtime_error("cannot start " + args[0]);
  posix_spawn_file_actions_destroy(&fa);
  return pid;
}

std::string read_file(const fs::path& p) {
  std::ifstream in(p);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

// VmRSS / VmHWM in MiB, CPU (utime + stime) in s of a live process.
struct ProcSample {
  double rss_mb = 0, hwm_mb = 0, cpu_s = 0;
};
ProcSample sample_proc(pid_t pid) {
  ProcSample s;
  std::istringstream status(read_file("/proc/" + std::to_string(pid) + "/status"));
  for (std::string line; std::getline(status, line);) {
    if (line.rfind("VmRSS:", 0) == 0) s.rss_mb = std::stod(line.substr(6)) / 1024;
    if (line.rfind("VmHWM:", 0) == 0) s.hwm_mb = std::stod(line.substr(6)) / 1024;
  }
  const std::string stat = read_file("/proc/" + std::to_string(pid) + "/stat");
  const auto close = stat.rfind(')');
  if (close != std::string::npos) {
    std::istringstream f(stat.substr(close + 2));
    std::string field;
    unsigned long long utime = 0, stime = 0;
    for (int i = 3; i <= 15 && f >> field; ++i) {
      if (i == 14) utime = std::stoull(field);
      if (i == 15) stime = std::stoull(field);
    }
    s.cpu_s = static_cast<double>(utime + stime) / static_cast<double>(sysconf(_SC_CLK_TCK));
  }
  return s;
}

bool wait_for_text(const fs::path& log, const std::string& needle, pid_t pid, double limit_s) {
  const auto end = Clock::now() + std::chrono::duration<double>(limit_s);
  while (Clock::now() < end) {
    if (read_file(log).find(needle) != std::string::npos) return true;
    if (waitpid(pid, nullptr, WNOHANG) == pid) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  return false;
}

int wait_exit(pid_t pid, double limit_s) {
  const auto end = Clock::now() + std::chrono::duration<double>(limit_s);
  int st = 0;
  while (waitpid(pid, &st, WNOHANG) != pid) {
    if (Clock::now() > end) {
      kill(pid, SIGKILL);
      waitpid(pid, &st, 0);
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  return WIFEXITED(st) ? WEXITSTATUS(st) : 128 + WTERMSIG(st);
}

void run_eval_daemon(const EvalDaemonArgs& a) {
  if (a.seconds <= 0 || a.sample_s <= 0) throw UsageError("--seconds and --sample-s must be > 0");
  const fs::path self = fs::read_symlink("/proc/self/exe");
  const fs::path inspectd = self.parent_path() / "cfrp-inspectd";
  if (!fs::exists(inspectd)) throw std::runtime_error(inspectd.string() + " not found");
  // Absolute: the daemon resolves the config's paths against the config file's directory.
  const fs::path dir = fs::absolute(
      a.out_dir.empty()
          ? fs::temp_directory_path() / ("cfrp-eval-daemon-" + std::to_string(getpid()))
          : fs::path(a.out_dir));
  fs::remove_all(dir / "scans.db");
  fs::create_directories(dir);
  const int port = 30000 + getpid() % 20000;
  daemon::DdsConfig dds;
  dds.domain_id = 1 + static_cast<std::uint32_t>(getpid() % 200);
  dds.interface_address = "127.0.0.1";
  dds.multicast = false;
  dds.peers = {"127.0.0.1"};
  dds.discovery_tag = "eval-daemon-" + std::to_string(getpid());
  std::ofstream(dir / "cfrp-inspect.toml")
      << "[service]\ncell = \"eval\"\nstore = \"" << (dir / "scans.db").string()
      << "\"\nreport_dir = \"" << (dir / "reports").string() << "\"\n"
      << "[sensor]\nfile = \"" << (dir / "sensor.toml").string() << "\"\n"
      << "[sensor.T_flange_camera]\nxyz_mm = [0.0, 45.0, 110.0]\n"
      << "q_wxyz = [0.7071067811865476, 0.0, 0.0, -0.7071067811865476]\n"
      << "[[part]]\nname = \"" << a.part << "\"\nprocedural = \"" << a.part << "\"\n"
      << "[part.T_base_part]\nxyz_mm = [1100.0, 0.0, 350.0]\n"
      << "q_wxyz = [0.7071067811865476, 0.0, 0.0, 0.7071067811865476]\n"
      << "[camera]\nid = \"127.0.0.1\"\nwidth = " << a.width << "\nheight = " << a.height << "\n"
      << "[pose]\nbind_address = \"127.0.0.1\"\nport = " << port
      << "\nrobot_address = \"127.0.0.1\"\n[illumination]\nled_index = \"device-time\"\n"
      << "[dds]\ndomain_id = " << dds.domain_id
      << "\ninterface_address = \"127.0.0.1\"\nmulticast = false\npeers = [\"127.0.0.1\"]\n"
      << "discovery_tag = \"" << dds.discovery_tag << "\"\n";

  std::vector<std::string> cell_args = {self.string(), "sim", "cell", "--part", a.part,
                                        "--field", a.field, "--speed-mps",
                                        std::to_string(a.speed_mps), "--width",
                                        std::to_string(a.width), "--height",
                                        std::to_string(a.height), "--prerender-s",
                                        std::to_string(a.prerender_s), "--pose-port",
                                        std::to_string(port), "--sensor-out",
                                        (dir / "sensor.toml").string(), "--loop-path"};
  cell_args.insert(cell_args.end(), a.cell_options.begin(), a.cell_options.end());
  std::fprintf(stderr, "eval daemon: pre-rendering %.1f s of the scan (%dx%d) ...\n",
               a.prerender_s, a.width, a.height);
  const pid_t cell = spawn_logged(cell_args, dir / "cell.log");
  if (!wait_for_text(dir / "cell.log", "sim epoch", cell, 3600)) {
    kill(cell, SIGKILL);
    throw std::runtime_error("the simulated cell did not start:\n" + read_file(dir / "cell.log"));
  }
  const double cell_cpu_prerender = sample_proc(cell).cpu_s;
  daemon::DdsDomain domain(dds);
  daemon::DdsMapSubscriber sub(domain);
  const std::vector<std::string> daemon_args = {inspectd.string(), "--config",
                                                (dir / "cfrp-inspect.toml").string(), "--scan",
                                                a.part};
  const pid_t d = spawn_logged(daemon_args, dir / "daemon.log");
  std::fprintf(stderr, "eval daemon: running %.0f s (logs in %s)\n", a.seconds, dir.c_str());

  // SIGINT/SIGTERM end the run early (results so far are still written); the children are
  // always stopped.
  g_eval_stop.store(false);
  std::signal(SIGINT, on_eval_signal);
  std::signal(SIGTERM, on_eval_signal);
  const auto t0 = Clock::now();
  json samples = json::array();
  std::vector<double> p50s, p99s;
  double peak_rss = 0, rss_at_minute = -1, max_after_minute = 0;
  auto next_sample = t0;
  while (Clock::now() - t0 < std::chrono::duration<double>(a.seconds) && !g_eval_stop.load()) {
    sub.wait_and_poll(50'000'000);
    const auto now = Clock::now();
    if (now < next_sample) continue;
    next_sample += std::chrono::duration_cast<Clock::duration>(
        std::chrono::duration<double>(a.sample_s));
    const double t = std::chrono::duration<double>(now - t0).count();
    const ProcSample ds = sample_proc(d), cs = sample_proc(cell);
    peak_rss = std::max(peak_rss, ds.hwm_mb);
    if (t >= 60 && rss_at_minute < 0) rss_at_minute = ds.rss_mb;
    if (t >= 60) max_after_minute = std::max(max_after_minute, ds.rss_mb);
    json s = {{"t_s", t}, {"rss_mb", ds.rss_mb}, {"daemon_cpu_s", ds.cpu_s},
              {"cell_cpu_s", cs.cpu_s - cell_cpu_prerender}, {"voxels", sub.map().size()}};
    if (const auto st = sub.last_status()) {
      std::uint64_t dropped = 0;
      for (const auto& x : st->dropped) dropped += x.count;
      s["frames_in"] = st->frames_in;
      s["pairs"] = st->pairs;
      s["sets"] = st->sets;
      s["dropped"] = dropped;
      s["fps_in"] = st->fps_in;
      s["sets_per_s"] = st->sets_per_s;
      s["latency_p50_ms"] = st->latency_p50_ms;
      s["latency_p99_ms"] = st->latency_p99_ms;
      s["coverage"] = st->coverage;
      if (st->latency_p99_ms > 0) {
        p50s.push_back(st->latency_p50_ms);
        p99s.push_back(st->latency_p99_ms);
      }
    }
    samples.push_back(s);
    std::fprintf(stderr, "  t %5.0f s  rss %.0f MB  %s\n", t, ds.rss_mb,
                 s.contains("sets") ? ("sets " + s["sets"].dump()).c_str() : "waiting");
  }
  const ProcSample dend = sample_proc(d), cend = sample_proc(cell);
  const auto last = sub.last_status();
  kill(d, SIGTERM);
  const int rc = wait_exit(d, 120);
  kill(cell, SIGTERM);
  wait_exit(cell, 30);

  auto median = [](std::vector<double> v) {
    if (v.empty()) return 0.0;
    std::sort(v.begin(), v.end());
    return v[v.size() / 2];
  };
  json out;
  out["seconds"] = a.seconds;
  out["image"] = {{"width", a.width}, {"height", a.height}};
  out["daemon_exit_code"] = rc;
  if (last) {
    out["frames_in"] = last->frames_in;
    out["pairs"] = last->pairs;
    out["sets"] = last->sets;
    out["fps_in"] = static_cast<double>(last->frames_in) / a.seconds;
    out["sets_per_s"] = static_cast<double>(last->sets) / a.seconds;
    json dropped = json::object();
    for (const auto& x : last->dropped) dropped[x.reason] = x.count;
    out["dropped"] = dropped;
    out["coverage"] = last->coverage;
  }
  out["latency_ms"] = {{"p50", median(p50s)}, {"p99", median(p99s)},
                       {"p99_max", p99s.empty() ? 0.0 : *std::max_element(p99s.begin(), p99s.end())}};
  out["peak_rss_mb"] = peak_rss;
  if (rss_at_minute > 0)
    out["rss_growth_after_first_minute"] = (max_after_minute - rss_at_minute) / rss_at_minute;
  out["cpu_s"] = {{"daemon", dend.cpu_s}, {"cell_serving", cend.cpu_s - cell_cpu_prerender},
                  {"cell_prerender", cell_cpu_prerender}};
  out["samples"] = samples;
  const fs::path report = dir / "reports" / "scan-1" / "report.json";
  if (fs::exists(report)) out["scan_report"] = json::parse(read_file(report));
  out["out_dir"] = dir.string();
  const std::string text = out.dump(2);
  if (!a.json_path.empty()) std::ofstream(a.json_path) << text << "\n";
  std::printf("%s\n", text.c_str());
}

}  // namespace

void add_eval_daemon_command(CLI::App& app) {
  CLI::App* eval = app.get_subcommand("eval");
  auto* cmd = eval->add_subcommand(
      "daemon", "cfrp-inspectd against the live simulated cell: rates, drops, latency, memory");
  auto a = std::make_shared<EvalDaemonArgs>();
  cmd->add_option("--seconds", a->seconds, "how long the daemon runs")->capture_default_str();
  cmd->add_option("--sample-s", a->sample_s, "sampling period of RSS and counters")
      ->capture_default_str();
  cmd->add_option("--part", a->part, "procedural part")->capture_default_str();
  cmd->add_option("--field", a->field, "fibre field preset")->capture_default_str();
  cmd->add_option("--speed-mps", a->speed_mps, "sensor speed")->capture_default_str();
  cmd->add_option("--width", a->width, "image width")->capture_default_str();
  cmd->add_option("--height", a->height, "image height")->capture_default_str();
  cmd->add_option("--prerender-s", a->prerender_s, "seconds of scan pre-rendered (looped)")
      ->capture_default_str();
  cmd->add_option("--cell-option", a->cell_options,
                  "extra `sim cell` option, repeatable (e.g. --cell-option=--pose-loss=0.2)");
  cmd->add_option("--out", a->out_dir, "working directory (config, logs, store, report)");
  cmd->add_option("--json", a->json_path, "write the result here");
  cmd->callback([a] { run_eval_daemon(*a); });
}

}  // namespace cfrp::tools
