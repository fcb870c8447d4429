// The systemd unit as shipped: `systemd-analyze verify` accepts it and `systemd-analyze security`
// rates it ≤ 2.5 ("OK" or better). The unit is configured against the build tree so its
// ExecStart binaries exist.
#include <gtest/gtest.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <regex>
#include <string>

namespace {

std::string run(const std::string& cmd, int* status) {
  std::string out;
  FILE* p = popen((cmd + " 2>&1").c_str(), "r");
  if (!p) return out;
  std::array<char, 4096> buf{};
  while (std::fgets(buf.data(), buf.size(), p)) out += buf.data();
  *status = pclose(p);
  return out;
}

bool have_systemd_analyze() {
  return std::filesystem::exists("/usr/bin/systemd-analyze") ||
         std::filesystem::exists("/bin/systemd-analyze");
}

TEST(SystemdUnit, Verifies) {
  if (!have_systemd_analyze()) GTEST_SKIP() << "systemd-analyze is not installed on this machine";
  int status = 0;
  const std::string out = run("systemd-analyze verify " CFRP_UNIT, &status);
  EXPECT_EQ(status, 0) << out;
  EXPECT_EQ(out.find("cfrp-inspectd.service:"), std::string::npos) << "warnings:\n" << out;
}

TEST(SystemdUnit, SecurityExposureAtMost2_5) {
  if (!have_systemd_analyze()) GTEST_SKIP() << "systemd-analyze is not installed on this machine";
  int status = 0;
  const std::string out = run("systemd-analyze security --offline=yes " CFRP_UNIT, &status);
  std::smatch m;
  const std::regex level(R"(Overall exposure level for \S+: ([0-9.]+))");
  ASSERT_TRUE(std::regex_search(out, m, level)) << out;
  const double exposure = std::stod(m[1]);
  EXPECT_LE(exposure, 2.5) << out;
}

}  // namespace
