// Tests for engine/core/config.hpp
#include "engine/core/config.hpp"

#include <gtest/gtest.h>

#include "tests/test_util.hpp"

namespace relnwm::config {
namespace {

enum class Mode { fast, exact };
constexpr std::array<std::pair<Mode, std::string_view>, 2> enum_table(Mode) {
  return {{{Mode::fast, "fast"}, {Mode::exact, "exact"}}};
}

struct Inner {
  int samples = 120;
  double sigma = 0.5;
  template <class V>
  void visit(V& v) {
    v("samples", samples, "candidates");
    v("sigma", sigma);
  }
  void validate() const {
    if (samples < 1) throw Error("samples: must be >= 1");
  }
};

struct Outer {
  std::string name = "demo";
  bool enabled = true;
  Mode mode = Mode::fast;
  std::vector<int> steps = {1, 2};
  std::uint16_t port = 8080;
  Inner planner;
  template <class V>
  void visit(V& v) {
    v("name", name);
    v("enabled", enabled);
    v("mode", mode, "speed or exactness");
    v("steps", steps);
    v("port", port);
    v("planner", planner);
  }
};

TEST(Config, AbsentKeysKeepDefaults) {
  const auto o = from_json<Outer>(Json::object(), "");
  EXPECT_EQ(o.name, "demo");
  EXPECT_EQ(o.planner.samples, 120);
  EXPECT_EQ(o.mode, Mode::fast);
}

TEST(Config, ReadsEveryKind) {
  const auto o = from_json<Outer>(parse(R"({"name":"x","enabled":false,"mode":"exact","steps":[3],"port":9000,
                                           "planner":{"samples":7,"sigma":2}})", "t"), "");
  EXPECT_EQ(o.name, "x");
  EXPECT_FALSE(o.enabled);
  EXPECT_EQ(o.mode, Mode::exact);
  EXPECT_EQ(o.steps, std::vector<int>{3});
  EXPECT_EQ(o.port, 9000);
  EXPECT_EQ(o.planner.samples, 7);
  EXPECT_DOUBLE_EQ(o.planner.sigma, 2.0);
}

TEST(Config, RoundTripsThroughJson) {
  Outer o;
  o.planner.samples = 33;
  o.mode = Mode::exact;
  const auto back = from_json<Outer>(to_json(o), "");
  EXPECT_EQ(to_json(back), to_json(o));
  EXPECT_EQ(to_json(o)["mode"], "exact");
}

TEST(Config, WrongTypeNamesTheKeyPath) {
  RELNWM_EXPECT_THROW_MESSAGE(from_json<Outer>(parse(R"({"planner":{"samples":"many"}})", "t"), ""), Error,
                              "planner.samples: expected integer, got string");
  RELNWM_EXPECT_THROW_MESSAGE(from_json<Outer>(parse(R"({"planner":{"samples":1.5}})", "t"), ""), Error,
                              "planner.samples: expected integer, got number");
  RELNWM_EXPECT_THROW_MESSAGE(from_json<Outer>(parse(R"({"steps":[1,"a"]})", "t"), "cfg"), Error,
                              "cfg.steps[1]: expected integer");
}

TEST(Config, UnknownKeyIsRejected) {
  RELNWM_EXPECT_THROW_MESSAGE(from_json<Outer>(parse(R"({"planner":{"samples":3,"samplez":4}})", "t"), ""), Error,
                              "planner.samplez: unknown key");
}

TEST(Config, UnknownEnumValueListsChoices) {
  RELNWM_EXPECT_THROW_MESSAGE(from_json<Outer>(parse(R"({"mode":"slow"})", "t"), ""), Error,
                              "mode: unknown value 'slow' (expected fast | exact)");
}

TEST(Config, OutOfRangeInteger) {
  RELNWM_EXPECT_THROW_MESSAGE(from_json<Outer>(parse(R"({"port":70000})", "t"), ""), Error, "port: 70000 is out of range");
  RELNWM_EXPECT_THROW_MESSAGE(from_json<Outer>(parse(R"({"port":-1})", "t"), ""), Error, "port: -1 is out of range");
}

TEST(Config, ValidateRunsWithThePath) {
  RELNWM_EXPECT_THROW_MESSAGE(from_json<Outer>(parse(R"({"planner":{"samples":0}})", "t"), ""), Error,
                              "planner: samples: must be >= 1");
}

TEST(Config, SyntaxErrorNamesTheSource) {
  RELNWM_EXPECT_THROW_MESSAGE(parse("{\"a\": ", "config/x.json"), Error, "config/x.json: invalid JSON at byte");
}

TEST(Config, DescribeListsNestedFieldsWithDefaults) {
  const std::string d = describe<Outer>("");
  EXPECT_NE(d.find("planner.samples = 120  (candidates)"), std::string::npos) << d;
  EXPECT_NE(d.find("mode = \"fast\""), std::string::npos) << d;
}

}  // namespace
}  // namespace relnwm::config
