// Tests for config/: one test per kind of error, unit conversion, key paths, diffing, and
// hostile inputs. All inputs are small TOML strings built in the test.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <array>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <numbers>
#include <string>
#include <vector>

#include "config/document.h"
#include "config/internal/nesting_scan.h"

namespace cfrp::config {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;
using ::testing::SizeIs;

enum class Protocol { kBinary, kRsi, kEgm };

struct LedConfig {
  double gain = 1.0;
  double angle_rad = 0.0;
};

struct SensorConfig {
  double standoff_m = 0.15;
  int led_count = 8;
  bool enabled = true;
  std::string name = "default";
  Protocol protocol = Protocol::kBinary;
  std::chrono::nanoseconds exposure{500'000};
  double rate_hz = 125.0;
  double max_inclination_rad = 10.0 * std::numbers::pi / 180.0;
  std::vector<LedConfig> leds;
};

void read(const Table& t, SensorConfig& c) {
  t.get_length("standoff_mm", c.standoff_m, Range::above(0));
  t.get("led_count", c.led_count, Range::between(1, 64));
  t.get("enabled", c.enabled);
  t.get("name", c.name);
  t.get_enum("protocol", c.protocol,
             {{"binary", Protocol::kBinary}, {"rsi", Protocol::kRsi}, {"egm", Protocol::kEgm}});
  t.get_duration("exposure_us", c.exposure, Range::above(0));
  t.get_frequency("rate_hz", c.rate_hz, Range::above(0));
  t.get_angle("max_inclination_deg", c.max_inclination_rad, Range::between(0, 90));
  for (const Table& led : t.tables("leds")) {
    LedConfig l;
    led.get("gain", l.gain, Range::at_least(0));
    led.get_angle("angle_deg", l.angle_rad);
    c.leds.push_back(l);
  }
}

// Reads [sensor] and finishes; returns the ConfigError's issues (empty if none was thrown).
std::vector<Issue> sensor_errors(const std::string& toml, SensorConfig* out = nullptr) {
  auto doc = Document::from_string(toml, "cell.toml");
  SensorConfig c;
  read(doc.table("sensor"), c);
  if (out) *out = c;
  try {
    doc.finish();
  } catch (const ConfigError& e) {
    return e.errors();
  }
  return {};
}

ConfigError parse_error(const std::string& toml) {
  try {
    Document::from_string(toml, "cell.toml");
  } catch (const ConfigError& e) {
    return e;
  }
  ADD_FAILURE() << "no ConfigError for:\n" << toml.substr(0, 200);
  return ConfigError({});
}

TEST(ConfigTest, ValidFileSetsMembersAndAbsentKeysKeepDefaults) {
  SensorConfig c;
  const auto errors = sensor_errors("[sensor]\nstandoff_mm = 120\nname = \"left\"\n", &c);
  EXPECT_THAT(errors, SizeIs(0));
  EXPECT_DOUBLE_EQ(c.standoff_m, 0.12);
  EXPECT_EQ(c.name, "left");
  EXPECT_EQ(c.led_count, 8);
  EXPECT_TRUE(c.enabled);
  EXPECT_EQ(c.exposure, std::chrono::microseconds(500));

  // A table that is absent altogether keeps every default.
  SensorConfig d;
  EXPECT_THAT(sensor_errors("", &d), SizeIs(0));
  EXPECT_DOUBLE_EQ(d.standoff_m, 0.15);
}

TEST(ConfigTest, ParseErrorNamesFileLineAndColumn) {
  const ConfigError e = parse_error("[sensor]\nstandoff_mm = 150\nled_count = \n");
  ASSERT_THAT(e.errors(), SizeIs(1));
  EXPECT_EQ(e.errors()[0].file, "cell.toml");
  EXPECT_EQ(e.errors()[0].line, 3);
  EXPECT_GT(e.errors()[0].column, 0);
  EXPECT_THAT(std::string(e.what()), HasSubstr("cell.toml:3:"));
  EXPECT_FALSE(e.errors()[0].message.empty());
}

TEST(ConfigTest, DuplicateKeyIsAParseError) {
  const ConfigError e = parse_error("[sensor]\nled_count = 8\nled_count = 9\n");
  ASSERT_THAT(e.errors(), SizeIs(1));
  EXPECT_EQ(e.errors()[0].line, 3);
}

TEST(ConfigTest, UnknownKeyNamesLineAndSuggestsClosestKey) {
  const auto errors = sensor_errors("[sensor]\nled_count = 8\nstandoff_mn = 150\n");
  ASSERT_THAT(errors, SizeIs(1));
  EXPECT_EQ(errors[0].line, 3);
  EXPECT_EQ(errors[0].column, 1);
  EXPECT_EQ(errors[0].key_path, "sensor.standoff_mn");
  EXPECT_THAT(errors[0].message, HasSubstr("did you mean 'standoff_mm'?"));
  EXPECT_EQ(errors[0].to_string(),
            "cell.toml:3:1: sensor.standoff_mn: unknown key (did you mean 'standoff_mm'?)");
}

TEST(ConfigTest, UnknownKeyWithoutCloseMatchListsValidKeys) {
  const auto errors = sensor_errors("[sensor]\nzzzzzzzz = 1\n");
  ASSERT_THAT(errors, SizeIs(1));
  EXPECT_THAT(errors[0].message, HasSubstr("valid keys here:"));
  EXPECT_THAT(errors[0].message, HasSubstr("standoff_mm"));
}

TEST(ConfigTest, MisspeltTopLevelTableIsReported) {
  const auto errors = sensor_errors("[sensr]\nstandoff_mm = 150\n");
  ASSERT_THAT(errors, SizeIs(1));
  EXPECT_EQ(errors[0].key_path, "sensr");
  EXPECT_EQ(errors[0].line, 1);
  EXPECT_THAT(errors[0].message, HasSubstr("did you mean 'sensor'?"));
}

TEST(ConfigTest, TypeMismatchNamesExpectedAndActualTypeAndKeepsDefault) {
  SensorConfig c;
  const auto errors = sensor_errors("[sensor]\n\nstandoff_mm = \"150\"\n", &c);
  ASSERT_THAT(errors, SizeIs(1));
  EXPECT_EQ(errors[0].line, 3);
  EXPECT_EQ(errors[0].key_path, "sensor.standoff_mm");
  EXPECT_EQ(errors[0].message, "expected a number, got a string \"150\"");
  EXPECT_DOUBLE_EQ(c.standoff_m, 0.15);
}

TEST(ConfigTest, FloatIntoIntegerAndIntoBoolAreTypeErrors) {
  const auto errors = sensor_errors("[sensor]\nled_count = 8.0\nenabled = 1\n");
  ASSERT_THAT(errors, SizeIs(2));
  EXPECT_THAT(errors[0].message, HasSubstr("expected an integer, got a floating-point number"));
  EXPECT_THAT(errors[1].message, HasSubstr("expected a boolean"));
}

TEST(ConfigTest, RangeViolationNamesBoundAndValueAndKeepsDefault) {
  SensorConfig c;
  const auto errors = sensor_errors("[sensor]\nstandoff_mm = -5\nled_count = 100\n", &c);
  ASSERT_THAT(errors, SizeIs(2));
  EXPECT_EQ(errors[0].line, 2);
  EXPECT_EQ(errors[0].message, "must be > 0, got -5");
  EXPECT_EQ(errors[1].line, 3);
  EXPECT_EQ(errors[1].message, "must be in [1, 64], got 100");
  EXPECT_DOUBLE_EQ(c.standoff_m, 0.15);
  EXPECT_EQ(c.led_count, 8);
}

TEST(ConfigTest, SeveralErrorsAreReportedAtOnceInFileOrder) {
  const std::string toml =
      "[sensor]\n"
      "protocol = 3\n"       // type
      "led_count = 0\n"      // range
      "standof_mm = 150\n"   // unknown
      "exposure_us = nan\n"  // not finite
      "[mapping]\n"          // unknown table
      "x = 1\n";
  auto doc = Document::from_string(toml, "cell.toml");
  SensorConfig c;
  read(doc.table("sensor"), c);
  try {
    doc.finish();
    FAIL() << "expected ConfigError";
  } catch (const ConfigError& e) {
    ASSERT_THAT(e.errors(), SizeIs(5));
    std::vector<int> lines;
    for (const Issue& i : e.errors()) lines.push_back(i.line);
    EXPECT_THAT(lines, ElementsAre(2, 3, 4, 5, 6));
    const std::string what = e.what();
    EXPECT_EQ(std::count(what.begin(), what.end(), '\n'), 4);  // one issue per line
    EXPECT_THAT(what, HasSubstr("cell.toml:5:15: sensor.exposure_us: must be a finite number"));
    EXPECT_THAT(what, HasSubstr("cell.toml:6:2: mapping: unknown key"));
  }
}

TEST(ConfigTest, UnitConversionAtTheBoundary) {
  auto doc = Document::from_string(
      "length_mm = 150\nlength_m = 0.2\nlength_um = 5\n"
      "angle_deg = 90\nangle_rad = 0.5\n"
      "exposure_ms = 2.5\nperiod_us = 4000\ntimeout_s = 3\n"
      "rate_khz = 1.5\n"
      "t_mm = [10, 20, -30]\nrpy_deg = [0, 90, 180]\n",
      "units.toml");
  const Table t = doc.root();
  double length = 0, length2 = 0, length3 = 0, angle = 0, angle2 = 0, rate = 0;
  std::chrono::nanoseconds exposure{}, period{}, timeout{};
  std::array<double, 3> t_m{}, rpy_rad{};
  t.get_length("length_mm", length);
  t.get_length("length_m", length2);
  t.get_length("length_um", length3);
  t.get_angle("angle_deg", angle);
  t.get_angle("angle_rad", angle2);
  t.get_duration("exposure_ms", exposure);
  t.get_duration("period_us", period);
  t.get_duration("timeout_s", timeout);
  t.get_frequency("rate_khz", rate);
  t.get_length("t_mm", t_m);
  t.get_angle("rpy_deg", rpy_rad);
  doc.finish();
  EXPECT_DOUBLE_EQ(length, 0.15);
  EXPECT_DOUBLE_EQ(length2, 0.2);
  EXPECT_DOUBLE_EQ(length3, 5e-6);
  EXPECT_DOUBLE_EQ(angle, std::numbers::pi / 2);
  EXPECT_DOUBLE_EQ(angle2, 0.5);
  EXPECT_EQ(exposure.count(), 2'500'000);
  EXPECT_EQ(period.count(), 4'000'000);
  EXPECT_EQ(timeout, std::chrono::seconds(3));
  EXPECT_DOUBLE_EQ(rate, 1500.0);
  EXPECT_DOUBLE_EQ(t_m[2], -0.03);
  EXPECT_DOUBLE_EQ(rpy_rad[2], std::numbers::pi);
}

TEST(ConfigTest, RangeBoundsAreInTheFileUnit) {
  auto doc = Document::from_string("standoff_mm = 40\n", "cell.toml");
  double standoff_m = 0.15;
  doc.root().get_length("standoff_mm", standoff_m, Range::between(50, 500));
  try {
    doc.finish();
    FAIL();
  } catch (const ConfigError& e) {
    EXPECT_EQ(e.errors().at(0).message, "must be in [50, 500], got 40");
  }
  EXPECT_DOUBLE_EQ(standoff_m, 0.15);
}

TEST(ConfigTest, KeyWithoutUnitSuffixIsAProgrammingError) {
  auto doc = Document::from_string("standoff = 1\n");
  double x = 0;
  std::chrono::nanoseconds d{};
  EXPECT_THROW(doc.root().get_length("standoff", x), std::logic_error);
  EXPECT_THROW(doc.root().get_length("standoff_deg", x), std::logic_error);
  EXPECT_THROW(doc.root().get_duration("standoff_m", d), std::logic_error);
}

TEST(ConfigTest, DurationOverflowIsAnError) {
  auto doc = Document::from_string("a_s = 9223372036854775807\nb_s = 1e30\n", "cell.toml");
  std::chrono::nanoseconds a{7}, b{7};
  doc.root().get_duration("a_s", a);
  doc.root().get_duration("b_s", b);
  try {
    doc.finish();
    FAIL();
  } catch (const ConfigError& e) {
    ASSERT_THAT(e.errors(), SizeIs(2));
    EXPECT_THAT(e.errors()[0].message, HasSubstr("too long"));
  }
  EXPECT_EQ(a.count(), 7);
  EXPECT_EQ(b.count(), 7);
}

TEST(ConfigTest, InvalidEnumNameListsValidNamesAndSuggests) {
  SensorConfig c;
  const auto errors = sensor_errors("[sensor]\nprotocol = \"binray\"\n", &c);
  ASSERT_THAT(errors, SizeIs(1));
  EXPECT_EQ(errors[0].line, 2);
  EXPECT_EQ(errors[0].message,
            "invalid value \"binray\" (did you mean 'binary'?); valid values: 'binary', 'rsi', "
            "'egm'");
  EXPECT_EQ(c.protocol, Protocol::kBinary);

  SensorConfig d;
  EXPECT_THAT(sensor_errors("[sensor]\nprotocol = \"egm\"\n", &d), SizeIs(0));
  EXPECT_EQ(d.protocol, Protocol::kEgm);
}

TEST(ConfigTest, NestedTablesAndArraysOfTablesHaveKeyPaths) {
  const std::string toml =
      "[sensor]\n"
      "standoff_mm = 150\n"
      "[[sensor.leds]]\n"
      "gain = 1.0\n"
      "[[sensor.leds]]\n"
      "gian = 2.0\n"  // line 6: unknown, suggest gain
      "[[sensor.leds]]\n"
      "gain = -1.0\n"  // line 8: range
      "angle_deg = 45\n";
  SensorConfig c;
  const auto errors = sensor_errors(toml, &c);
  ASSERT_THAT(errors, SizeIs(2));
  EXPECT_EQ(errors[0].key_path, "sensor.leds[1].gian");
  EXPECT_EQ(errors[0].line, 6);
  EXPECT_THAT(errors[0].message, HasSubstr("did you mean 'gain'?"));
  EXPECT_EQ(errors[1].key_path, "sensor.leds[2].gain");
  EXPECT_EQ(errors[1].line, 8);
  ASSERT_THAT(c.leds, SizeIs(3));
  EXPECT_DOUBLE_EQ(c.leds[2].gain, 1.0);  // default kept
  EXPECT_DOUBLE_EQ(c.leds[2].angle_rad, std::numbers::pi / 4);
}

TEST(ConfigTest, SubTableOfWrongTypeAndArrayElementOfWrongType) {
  const std::string toml =
      "sensor = 5\n"
      "[mapping]\n"
      "weights = [1.0, \"two\", 3]\n"
      "ids = [1, 2.5]\n"
      "names = [\"a\", 1]\n"
      "cams = [1, {gain = 2}]\n";
  auto doc = Document::from_string(toml, "cell.toml");
  SensorConfig c;
  read(doc.table("sensor"), c);
  const Table m = doc.table("mapping");
  std::vector<double> weights{9};
  std::vector<int> ids{9};
  std::vector<std::string> names{"x"};
  m.get("weights", weights);
  m.get("ids", ids);
  m.get("names", names);
  for (const Table& cam : m.tables("cams")) {
    double g = 0;
    cam.get("gain", g);
  }
  try {
    doc.finish();
    FAIL();
  } catch (const ConfigError& e) {
    std::vector<std::string> paths;
    for (const Issue& i : e.errors()) paths.push_back(i.key_path + ": " + i.message);
    EXPECT_THAT(paths, ElementsAre("sensor: expected a table, got an integer 5",
                                   "mapping.weights[1]: expected a number, got a string \"two\"",
                                   "mapping.ids[1]: expected an integer, got a floating-point "
                                   "number 2.5",
                                   "mapping.names[1]: expected a string, got an integer 1",
                                   "mapping.cams[0]: expected a table, got an integer 1"));
  }
  EXPECT_THAT(weights, ElementsAre(9));  // partially bad arrays are not written
  EXPECT_THAT(ids, ElementsAre(9));
}

TEST(ConfigTest, FixedSizeArrayNeedsExactLength) {
  auto doc = Document::from_string("t_mm = [1, 2]\n", "cell.toml");
  std::array<double, 3> t{};
  doc.root().get_length("t_mm", t);
  try {
    doc.finish();
    FAIL();
  } catch (const ConfigError& e) {
    EXPECT_EQ(e.errors().at(0).message, "expected an array of 3 numbers, got 2 elements");
  }
}

TEST(ConfigTest, IntegerOverflowIsAnErrorNotAWrap) {
  // Beyond int64: the TOML parser rejects the literal.
  const ConfigError e = parse_error("[sensor]\nled_count = 99999999999999999999\n");
  EXPECT_EQ(e.errors().at(0).line, 2);
  // Beyond int: our range check.
  auto doc = Document::from_string("a = 3000000000\nb = -1\n", "cell.toml");
  int a = 1;
  std::uint16_t b = 1;
  doc.root().get("a", a);
  doc.root().get("b", b);
  try {
    doc.finish();
    FAIL();
  } catch (const ConfigError& err) {
    ASSERT_THAT(err.errors(), SizeIs(2));
    EXPECT_EQ(err.errors()[0].message,
              "out of range: must be in [-2147483648, 2147483647], got 3000000000");
    EXPECT_EQ(err.errors()[1].message, "out of range: must be in [0, 65535], got -1");
  }
  EXPECT_EQ(a, 1);
  EXPECT_EQ(b, 1);
}

TEST(ConfigTest, NanAndInfAreRejected) {
  auto doc = Document::from_string("a = nan\nb = -inf\nc = [1.0, inf]\n", "cell.toml");
  double a = 1, b = 1;
  std::vector<double> c;
  doc.root().get("a", a);
  doc.root().get("b", b);
  doc.root().get("c", c);
  try {
    doc.finish();
    FAIL();
  } catch (const ConfigError& e) {
    ASSERT_THAT(e.errors(), SizeIs(3));
    EXPECT_EQ(e.errors()[1].message, "must be a finite number, got -inf");
    EXPECT_EQ(e.errors()[2].key_path, "c[1]");
  }
  EXPECT_EQ(a, 1);
}

TEST(ConfigTest, RequireCheckAndValidateFailuresAreCollected) {
  auto doc = Document::from_string("[scan]\nmin_mm = 5\nmax_mm = 3\n", "cell.toml");
  const Table t = doc.table("scan");
  double lo = 0, hi = 0;
  t.get_length("min_mm", lo);
  t.get_length("max_mm", hi);
  t.check(lo < hi, "max_mm", "must be greater than min_mm");
  t.require("mesh_file");
  const std::vector<std::string> validate_result = {"coverage target unreachable"};
  for (const std::string& problem : validate_result) t.report("", problem);
  try {
    doc.finish();
    FAIL();
  } catch (const ConfigError& e) {
    ASSERT_THAT(e.errors(), SizeIs(3));
    EXPECT_EQ(e.errors()[0].to_string(), "cell.toml:1:1: scan.mesh_file: missing required key");
    EXPECT_EQ(e.errors()[1].to_string(), "cell.toml:1:1: scan: coverage target unreachable");
    EXPECT_EQ(e.errors()[2].to_string(),
              "cell.toml:3:10: scan.max_mm: must be greater than min_mm");
  }
}

TEST(ConfigTest, TableFinishReportsOnlyItsSubtree) {
  auto doc = Document::from_string("[a]\nx = 1\ny = 2\n[b]\nz = \"s\"\n", "cell.toml");
  const Table a = doc.table("a");
  const Table b = doc.table("b");
  double x = 0, z = 0;
  a.get("x", x);
  b.get("z", z);  // type error in b
  try {
    a.finish();
    FAIL();
  } catch (const ConfigError& e) {
    ASSERT_THAT(e.errors(), SizeIs(1));
    EXPECT_EQ(e.errors()[0].key_path, "a.y");
  }
  try {
    doc.finish();
    FAIL();
  } catch (const ConfigError& e) {
    EXPECT_THAT(e.errors(), SizeIs(2));  // a.y reported once, plus b.z
  }
}

TEST(ConfigTest, HasKeysAndQuotedKeyPaths) {
  auto doc = Document::from_string(
      "[cameras.left]\nrate_hz = 10\n[cameras.\"right cam\"]\nrate_hz = -1\n", "cell.toml");
  const Table cams = doc.table("cameras");
  EXPECT_TRUE(cams.has("left"));
  EXPECT_FALSE(cams.has("centre"));
  EXPECT_THAT(cams.keys(), ElementsAre("left", "right cam"));
  for (const std::string& name : cams.keys()) {
    double rate = 0;
    cams.table(name).get_frequency("rate_hz", rate, Range::above(0));
  }
  try {
    doc.finish();
    FAIL();
  } catch (const ConfigError& e) {
    ASSERT_THAT(e.errors(), SizeIs(1));
    EXPECT_EQ(e.errors()[0].key_path, "cameras.\"right cam\".rate_hz");
  }
}

TEST(ConfigTest, FilesPathsAndFileErrors) {
  const std::filesystem::path dir = std::filesystem::path(testing::TempDir()) / "cfrp_config_test";
  std::filesystem::create_directories(dir);
  const std::filesystem::path file = dir / "cell.toml";
  {
    std::ofstream out(file);
    out << "mesh_file = \"parts/three_hills.stl\"\nabs_file = \"/data/x.ply\"\n";
  }
  auto doc = Document::from_file(file);
  std::filesystem::path mesh, abs;
  doc.root().get_path("mesh_file", mesh);
  doc.root().get_path("abs_file", abs);
  doc.finish();
  EXPECT_EQ(mesh, dir / "parts" / "three_hills.stl");
  EXPECT_EQ(abs, "/data/x.ply");

  try {
    Document::from_file(dir / "missing.toml");
    FAIL();
  } catch (const ConfigError& e) {
    EXPECT_THAT(std::string(e.what()), HasSubstr("missing.toml: cannot open"));
  }
  EXPECT_THROW(Document::from_file(dir), ConfigError);
  std::filesystem::remove_all(dir);
}

TEST(ConfigTest, HostileInputsGiveErrorsNotCrashes) {
  // 50 000-segment headers and dotted keys crash toml++ 3.3 itself; the guard rejects them.
  std::string header = "[a";
  std::string dotted = "a";
  for (int i = 0; i < 50'000; ++i) {
    header += ".a";
    dotted += ".a";
  }
  EXPECT_EQ(parse_error(header + "]\nx = 1\n").errors().at(0).line, 1);
  EXPECT_THAT(parse_error(dotted + " = 1\n").errors().at(0).message, HasSubstr("nesting"));
  EXPECT_THAT(parse_error("x = " + std::string(5000, '[') + std::string(5000, ']')).errors(),
              SizeIs(1));
  EXPECT_THAT(parse_error("x = " + std::string(5000, '{')).errors(), SizeIs(1));
  // Deep nesting that is not nesting: brackets and dots in strings and comments.
  auto ok = Document::from_string("s = \"" + std::string(5000, '[') + "\"\n# " + dotted + "\n" +
                                  "m = '''\n" + header + "\n'''\n");
  ok.root().has("s");
  // Over the size limit.
  EXPECT_THAT(
      parse_error("s = \"" + std::string(kMaxFileBytes, 'x') + "\"\n").errors().at(0).message,
      HasSubstr("too large"));
  // Binary junk.
  std::string junk;
  for (int i = 0; i < 4096; ++i) junk += static_cast<char>((i * 7919) % 256);
  EXPECT_THROW(Document::from_string(junk), ConfigError);
  // A very long unknown key does not make suggestions quadratic or crash.
  auto doc = Document::from_string(std::string(100'000, 'k') + " = 1\n");
  int x = 0;
  doc.root().get("k", x);
  EXPECT_THROW(doc.finish(), ConfigError);
}

TEST(ConfigTest, NestingScanAcceptsRealisticConfigs) {
  const std::string toml =
      "[sensor.camera.intrinsics]\nfx = 1.5\n"
      "[[sensor.leds]]\npos_mm = [1.0, 2.0, 3.0]\n"
      "x = {a.b = {c = [[1, 2], [3.5, 4.25]]}}\n"
      "T_flange_camera = { t_mm = [0.1, 0.2, 0.3], q = [1.0, 0.0, 0.0, 0.0] }\n";
  EXPECT_FALSE(internal::find_excess_nesting(toml, kMaxNestingDepth).has_value());
  EXPECT_NO_THROW(Document::from_string(toml));
  // The estimate grows with real depth.
  std::string deep = "x = ";
  for (int i = 0; i < 40; ++i) deep += '[';
  EXPECT_TRUE(internal::find_excess_nesting(deep, 32).has_value());
  EXPECT_FALSE(internal::find_excess_nesting(deep, 48).has_value());
}

TEST(ConfigTest, ChangedTablesNamesTopLevelTablesThatDiffer) {
  auto a = Document::from_string(
      "log_level = \"info\"\n[sensor]\nstandoff_mm = 150\nleds = [1, 2]\n"
      "[mapping]\nvoxel_mm = 1.0\n[store]\npath = \"x\"\n");
  auto b = Document::from_string(
      "# same content, other formatting\nlog_level = 'info'\n"
      "[mapping]\nvoxel_mm = 2.0\n"
      "[sensor]\nleds = [ 1, 2 ]\nstandoff_mm = 0x96\n"
      "[thermo]\nflash = true\n");
  EXPECT_THAT(changed_tables(a, b), ElementsAre("mapping", "store", "thermo"));
  EXPECT_THAT(changed_tables(a, a), SizeIs(0));
  // Integer and float are different content (150 vs 150.0) — the type is part of the value.
  auto c = Document::from_string(
      "[sensor]\nstandoff_mm = 150.0\nleds = [1, 2]\n"
      "log_level = \"info\"\n");
  EXPECT_THAT(changed_tables(a, c), ElementsAre("log_level", "mapping", "sensor", "store"));
}

}  // namespace
}  // namespace cfrp::config
