// The cfrp-inspect command line as a user meets it: real processes, real files.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <string>

#include "geometry/mesh.h"
#include "sim/fibre_field.h"

namespace {

namespace fs = std::filesystem;

struct ProcessResult {
  int exit_code = -1;
  std::string output;  // stdout + stderr
};

ProcessResult run(const std::string& args) {
  const std::string cmd = std::string(CFRP_INSPECT_BIN) + " " + args + " 2>&1";
  ProcessResult r;
  FILE* p = popen(cmd.c_str(), "r");
  if (!p) return r;
  std::array<char, 4096> buf;
  while (std::fgets(buf.data(), buf.size(), p)) r.output += buf.data();
  const int status = pclose(p);
  r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return r;
}

fs::path temp_dir(const std::string& name) {
  const fs::path d = fs::temp_directory_path() / ("cfrp_cli_test_" + name + "_" +
                                                  std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

fs::path data_dir() {
  const char* env = std::getenv("CFRP_DATA_DIR");
  return env ? fs::path(env) : fs::path(CFRP_DEFAULT_DATA_DIR);
}

TEST(CliTest, UnknownPartIsAUsageErrorListingTheParts) {
  const ProcessResult r = run("sim render --part no_such_part --out " + temp_dir("p").string());
  EXPECT_EQ(r.exit_code, 2) << r.output;
  EXPECT_NE(r.output.find("three_hills"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("no_such_part"), std::string::npos) << r.output;
}

TEST(CliTest, BadArgumentsAreUsageErrors) {
  const std::string out = temp_dir("bad").string();
  struct Case {
    std::string args, expect;
  } cases[] = {
      {"sim render --field spaghetti --out " + out, "spaghetti"},
      {"sim render --path spiral --out " + out, "spiral"},
      {"sim render --frames 2 --seconds 1 --out " + out, "--seconds"},
      {"sim render --threads 0 --out " + out, "--threads"},
      {"sim render --speed-mps abc --out " + out, "speed"},
      {"sim render", "--out"},
      {"sim", "subcommand"},
  };
  for (const auto& c : cases) {
    const ProcessResult r = run(c.args);
    EXPECT_EQ(r.exit_code, 2) << c.args << "\n" << r.output;
    EXPECT_NE(r.output.find(c.expect), std::string::npos) << c.args << "\n" << r.output;
  }
}

TEST(CliTest, HostileMeshFileIsAClearError) {
  const fs::path d = temp_dir("hostile");
  std::ofstream(d / "broken.stl", std::ios::binary) << std::string(80, 'x') << "\x10\x00";
  const ProcessResult r = run("sim render --part " + (d / "broken.stl").string() + " --out " +
                    (d / "out").string());
  EXPECT_EQ(r.exit_code, 1) << r.output;
  EXPECT_NE(r.output.find("broken.stl"), std::string::npos) << r.output;
  const ProcessResult u = run("sim render --part " + (d / "broken.stl").string() + " --units furlong --out " +
                    (d / "out").string());
  EXPECT_EQ(u.exit_code, 2) << u.output;
  EXPECT_NE(u.output.find("furlong"), std::string::npos) << u.output;
}

TEST(CliTest, TooManyFramesForThePathIsRejected) {
  const ProcessResult r = run("sim render --part three_hills --path rotate --seconds 60 --out " +
                    temp_dir("long").string());
  EXPECT_NE(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("path lasts"), std::string::npos) << r.output;
}

TEST(CliTest, PartsAreWrittenAndLoadBack) {
  const fs::path d = temp_dir("parts");
  const ProcessResult r = run("sim parts --out " + d.string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  for (const char* name : {"three_hills", "spherical_bump", "complex_part"}) {
    const auto stl = cfrp::geometry::load_mesh(d / (std::string(name) + ".stl"), {1e-3, 1e-14});
    const auto ply = cfrp::geometry::load_mesh(d / (std::string(name) + ".ply"), {1e-3, 1e-14});
    EXPECT_EQ(stl.mesh.num_faces(), ply.mesh.num_faces()) << name;
    EXPECT_GT(stl.mesh.num_faces(), 5000u) << name;
  }
}

// Renders a short scan of a real CAD mesh whose thin axis is Y, with a field file, and checks the
// recording a later stage will read.
TEST(CliTest, RendersRealTrayMeshWithFieldFileIntoACompleteRecording) {
  const fs::path tray = data_dir() / "meshes" / "1002_tray_bottom.STL";
  if (!fs::exists(tray)) GTEST_SKIP() << "shared data not found: " << tray << " (set CFRP_DATA_DIR)";
  const fs::path d = temp_dir("tray");
  // A per-face field file for the tray: unidirectional at 30°.
  const auto mesh = cfrp::geometry::load_mesh(tray, {1e-3, 1e-14}).mesh;
  cfrp::sim::FibreFieldConfig fc;
  fc.angle_deg = 30;
  cfrp::sim::write_fibre_field(d / "field.ply", mesh, *cfrp::sim::make_fibre_field(fc));
  const ProcessResult a = run("sim render --part " + tray.string() + " --units mm --field " +
                              (d / "field.ply").string() +
                              " --frames 2 --truth-stride 1 --out " + (d / "a").string());
  ASSERT_EQ(a.exit_code, 0) << a.output;
  const auto meta = nlohmann::json::parse(std::ifstream(d / "a" / "recording.json"));
  EXPECT_EQ(meta["format"], "cfrp-recording");
  EXPECT_EQ(meta["frames"], 2);
  EXPECT_EQ(meta["faces"], 4520);
  const cv::Mat img = cv::imread((d / "a" / "frames" / "000001.png").string(), cv::IMREAD_UNCHANGED);
  ASSERT_FALSE(img.empty());
  EXPECT_EQ(img.type(), CV_16UC1);
  EXPECT_EQ(img.cols, 800);
  EXPECT_EQ(img.rows, 400);
  double mn, mx;
  cv::minMaxLoc(img, &mn, &mx);
  EXPECT_LE(mx, 4095.0);
  EXPECT_GT(mx, 1000.0);  // the camera sees the tray's large face
  const auto truth = nlohmann::json::parse(std::ifstream(d / "a" / "truth" / "truth.json"));
  ASSERT_EQ(truth["frames"].size(), 2u);
  // The optical axis looks along -Y (onto the large face).
  const auto q = truth["frames"][0]["T_part_camera"]["q_wxyz"];
  const Eigen::Quaterniond rot(q[0].get<double>(), q[1].get<double>(), q[2].get<double>(),
                               q[3].get<double>());
  EXPECT_GT((rot * Eigen::Vector3d::UnitZ()).dot(-Eigen::Vector3d::UnitY()), 0.99);
  // A field file that does not match the mesh is a clear error.
  std::ofstream(d / "bad_field.ply") << "ply\nformat ascii 1.0\nelement face 1\nproperty float fx\n"
                                        "property float fy\nproperty float fz\nend_header\n1 0 0\n";
  const ProcessResult b = run("sim render --part " + tray.string() + " --field " +
                              (d / "bad_field.ply").string() + " --frames 1 --out " +
                              (d / "b").string());
  EXPECT_NE(b.exit_code, 0) << b.output;
  EXPECT_NE(b.output.find("bad_field.ply"), std::string::npos) << b.output;
  // poses.csv: header + one row per 4 ms over the span and lead-in.
  std::ifstream poses(d / "a" / "poses.csv");
  std::string line;
  int rows = -1;
  while (std::getline(poses, line)) ++rows;
  EXPECT_EQ(rows, meta["poses"].get<int>());
  EXPECT_GT(rows, 50);
}

}  // namespace

namespace {

TEST(CliTest, RendersEveryProceduralPartOnEveryPath) {
  for (const char* part : {"three_hills", "spherical_bump", "complex_part"}) {
    for (const char* path : {"coverage", "rotate", "6dof"}) {
      const fs::path d = temp_dir(std::string("all_") + part + "_" + path);
      const ProcessResult r = run(std::string("sim render --part ") + part + " --path " + path +
                                  " --field twill --frames 1 --start-s 3 --truth-stride 0 --out " +
                                  d.string());
      ASSERT_EQ(r.exit_code, 0) << part << " " << path << "\n" << r.output;
      const cv::Mat img = cv::imread((d / "frames" / "000000.png").string(), cv::IMREAD_UNCHANGED);
      ASSERT_FALSE(img.empty()) << part << " " << path;
      double mn, mx;
      cv::minMaxLoc(img, &mn, &mx);
      EXPECT_GT(mx, 1000.0) << part << " " << path << ": the part is not in view";
    }
  }
}

// eval map scores a stored map against the field at each voxel (not on the field's gaps, which
// have no fibre): a map synthesised from the UD 30° field itself scores ≈ 0, and against the
// UD 0° field ≈ 30°.
TEST(CliTest, EvalMapScoresAStoredMapAgainstTheFieldAtEachVoxel) {
  const fs::path d = temp_dir("evalmap");
  const std::string store = (d / "scans.db").string();
  const ProcessResult s =
      run("report synth --part three_hills --field ud30 --density 0.5 --store " + store);
  ASSERT_EQ(s.exit_code, 0) << s.output;
  const auto score = [&](const std::string& field) {
    const std::string out = (d / (field + ".json")).string();
    const ProcessResult r = run("eval map --store " + store + " --field " + field + " --json " + out);
    EXPECT_EQ(r.exit_code, 0) << r.output;
    std::ifstream f(out);
    const nlohmann::json j = nlohmann::json::parse(f);
    // Every voxel is scored, or counted as on a gap (no fibre there), as a "no fibre" voxel of
    // the map, or invalid.
    EXPECT_EQ(j["azimuth_error_deg"]["all"]["voxels"].get<std::uint64_t>() +
                  j["voxels_on_gaps"].get<std::uint64_t>() + j["voxels_no_fibre"].get<std::uint64_t>() +
                  j["voxels_skipped"].get<std::uint64_t>(),
              j["voxels_in_map"].get<std::uint64_t>());
    EXPECT_GT(j["voxels_on_gaps"].get<std::uint64_t>(), 0u) << "the UD fields have gaps";
    return j["azimuth_error_deg"]["all"];
  };
  const auto same = score("ud30");
  EXPECT_GT(same["voxels"].get<int>(), 1000);
  // Not exactly 0: a voxel keeps one sample's direction, and the waviness varies across a voxel.
  EXPECT_LT(same["median"].get<double>(), 0.1);
  EXPECT_LT(same["p95"].get<double>(), 0.5);
  const auto other = score("ud0");
  EXPECT_NEAR(other["median"].get<double>(), 30.0, 2.0);
  const ProcessResult bad = run("eval map --store " + (d / "missing.db").string() + " --field ud30");
  EXPECT_EQ(bad.exit_code, 2) << bad.output;
  fs::remove_all(d);
}

}  // namespace
