// Tests for robot/dataset/pickle_reader.cpp
#include "robot/dataset/pickle_reader.hpp"

#include <gtest/gtest.h>

#include <cstring>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

#include "engine/core/error.hpp"
#include "tests/test_util.hpp"

namespace relnwm::robot {
namespace {

using Bytes = std::vector<std::uint8_t>;
using K = PickleValue::Kind;
using namespace std::string_literals;  // pickles hold NUL bytes

#define EXPECT_THROW_MESSAGE(stmt, substring) RELNWM_EXPECT_THROW_MESSAGE(stmt, ::relnwm::Error, substring)

const std::string kDir = std::string(RELNWM_TEST_DATA_DIR) + "/pickles/";

Bytes fixture(const std::string& name) {
  std::ifstream in(kDir + name, std::ios::binary);
  EXPECT_TRUE(in) << kDir + name;
  return Bytes(std::istreambuf_iterator<char>(in), {});
}

Bytes bytes_of(const std::string& s) { return Bytes(s.begin(), s.end()); }

PickleValue parse(const std::string& s) { return parse_pickle(bytes_of(s), "test.pkl"); }

const PickleValue& at(const PickleValue& dict, const std::string& key) {
  const PickleValue* v = dict.find(key);
  if (!v) throw std::runtime_error("missing key " + key);
  return *v;
}

const int kProtocols[] = {2, 3, 4, 5};
constexpr int kT = 5;  // make_pickles.py: position[i] = (0.5 i, -0.25 i), yaw[i] = 0.1 i

void expect_traj(const PickleValue& v, bool f32, bool yaw_column, const std::string& what) {
  SCOPED_TRACE(what);
  ASSERT_EQ(v.kind, K::Dict);
  ASSERT_EQ(v.entries.size(), 2u);
  const auto& pos = at(v, "position");
  const auto& yaw = at(v, "yaw");
  ASSERT_EQ(pos.kind, K::NdArray);
  ASSERT_EQ(yaw.kind, K::NdArray);
  EXPECT_EQ(pos.array.dtype, f32 ? "<f4" : "<f8");
  EXPECT_EQ(yaw.array.dtype, f32 ? "<f4" : "<f8");
  EXPECT_EQ(pos.array.shape, (std::vector<std::int64_t>{kT, 2}));
  EXPECT_EQ(yaw.array.shape, yaw_column ? (std::vector<std::int64_t>{kT, 1}) : (std::vector<std::int64_t>{kT}));
  ASSERT_EQ(pos.array.size(), 2u * kT);
  ASSERT_EQ(yaw.array.size(), std::size_t{kT});
  for (int i = 0; i < kT; ++i) {
    EXPECT_EQ(pos.array.data[2 * i], 0.5 * i);
    EXPECT_EQ(pos.array.data[2 * i + 1], -0.25 * i);
    const double y = f32 ? static_cast<double>(static_cast<float>(0.1 * i)) : 0.1 * i;
    EXPECT_EQ(yaw.array.data[i], y) << i;
  }
}

TEST(PickleReader, TrajectoryFixturesOfEveryProtocolDecodeToTheirFormula) {
  for (int p : kProtocols) {
    const std::string pre = "traj_p" + std::to_string(p);
    expect_traj(parse_pickle(fixture(pre + "_f8.pkl"), pre + "_f8"), false, false, pre + "_f8");
    expect_traj(parse_pickle(fixture(pre + "_f4.pkl"), pre + "_f4"), true, false, pre + "_f4");
    expect_traj(parse_pickle(fixture(pre + "_yaw_col.pkl"), pre + "_yaw_col"), false, true, pre + "_yaw_col");
    // Fortran-ordered data (BUILD's is_fortran at protocol 2-4, _frombuffer's order 'F' at 5)
    // comes out in C order.
    expect_traj(parse_pickle(fixture(pre + "_fortran.pkl"), pre + "_fortran"), false, false, pre + "_fortran");
  }
}

TEST(PickleReader, ListValuedTrajectoriesKeepTheirListStructure) {
  const auto lists = load_pickle(kDir + "traj_p4_lists.pkl");
  ASSERT_EQ(at(lists, "position").kind, K::List);
  ASSERT_EQ(at(lists, "position").items.size(), std::size_t{kT});
  for (int i = 0; i < kT; ++i) {
    const auto& row = at(lists, "position").items[i];
    ASSERT_EQ(row.kind, K::List);
    ASSERT_EQ(row.items.size(), 2u);
    EXPECT_EQ(row.items[0].number, 0.5 * i);
    EXPECT_EQ(row.items[1].number, -0.25 * i);
    EXPECT_EQ(at(lists, "yaw").items[i].kind, K::Float);
    EXPECT_EQ(at(lists, "yaw").items[i].number, 0.1 * i);
  }
  // numpy scalars (np.float64) in a list arrive as plain floats
  const auto tuples = load_pickle(kDir + "traj_p2_tuples.pkl");
  for (int i = 0; i < kT; ++i) {
    EXPECT_EQ(at(tuples, "position").items[i].kind, K::Tuple);
    EXPECT_EQ(at(tuples, "position").items[i].items[1].number, -0.25 * i);
    EXPECT_EQ(at(tuples, "yaw").items[i].kind, K::Float);
    EXPECT_EQ(at(tuples, "yaw").items[i].number, 0.1 * i);
  }
  const auto rows = load_pickle(kDir + "traj_p4_row_arrays.pkl");
  for (int i = 0; i < kT; ++i) {
    const auto& row = at(rows, "position").items[i];
    ASSERT_EQ(row.kind, K::NdArray);
    EXPECT_EQ(row.array.shape, (std::vector<std::int64_t>{2}));
    EXPECT_EQ(row.array.data, (std::vector<double>{0.5 * i, -0.25 * i}));
  }
}

TEST(PickleReader, MiscFixturesOfEveryProtocolDecodeToWhatTheScriptWrote) {
  for (int p : kProtocols) {
    const std::string name = "misc_p" + std::to_string(p) + ".pkl";
    SCOPED_TRACE(name);
    const auto v = load_pickle(kDir + name);
    ASSERT_EQ(v.kind, K::Dict);
    ASSERT_EQ(v.entries.size(), 20u);
    EXPECT_EQ(v.entries[0].first.text, "none");  // insertion order
    EXPECT_EQ(at(v, "none").kind, K::None);
    EXPECT_EQ(at(v, "true").kind, K::Bool);
    EXPECT_TRUE(at(v, "true").boolean);
    EXPECT_FALSE(at(v, "false").boolean);
    const std::vector<std::int64_t> ints = {0,       255,          256,        65535,          65536,
                                            -1,      -5,           2147483647, -2147483648LL, 1LL << 40,
                                            INT64_MIN, INT64_MAX};
    ASSERT_EQ(at(v, "ints").items.size(), ints.size());
    for (std::size_t i = 0; i < ints.size(); ++i) {
      EXPECT_EQ(at(v, "ints").items[i].kind, K::Int);
      EXPECT_EQ(at(v, "ints").items[i].integer, ints[i]) << i;
    }
    EXPECT_EQ(at(v, "float").number, -2.5);
    EXPECT_EQ(at(v, "text").kind, K::String);
    EXPECT_EQ(at(v, "text").text, "h\xc3\xa9llo \xe2\x98\x83");
    EXPECT_EQ(at(v, "bytes").kind, K::Bytes);
    EXPECT_EQ(at(v, "bytes").text, std::string("\x00\x01\xff", 3));
    const auto& tup = at(v, "tuple");
    ASSERT_EQ(tup.kind, K::Tuple);
    ASSERT_EQ(tup.items.size(), 3u);
    EXPECT_EQ(tup.items[0].integer, 1);
    EXPECT_EQ(tup.items[1].text, "two");
    EXPECT_EQ(tup.items[2].number, 3.0);
    const auto& empty = at(v, "empty");
    ASSERT_EQ(empty.items.size(), 3u);
    EXPECT_EQ(empty.items[0].kind, K::Tuple);
    EXPECT_EQ(empty.items[1].kind, K::List);
    EXPECT_EQ(empty.items[2].kind, K::Dict);
    EXPECT_TRUE(empty.items[0].items.empty() && empty.items[1].items.empty() && empty.items[2].entries.empty());
    const auto& nested = at(v, "nested");  // [[1, [2, [3]]]]
    EXPECT_EQ(nested.items[0].items[1].items[1].items[0].integer, 3);
    const auto& shared = at(v, "shared");  // the same list twice, through the memo
    ASSERT_EQ(shared.items.size(), 2u);
    for (const auto& l : shared.items) {
      ASSERT_EQ(l.items.size(), 2u);
      EXPECT_EQ(l.items[0].integer, 1);
      EXPECT_EQ(l.items[1].integer, 2);
    }
    EXPECT_EQ(at(v, "i8").array.dtype, "<i8");
    EXPECT_EQ(at(v, "i8").array.shape, (std::vector<std::int64_t>{2, 3}));
    EXPECT_EQ(at(v, "i8").array.data, (std::vector<double>{-2, -1, 0, 1, 2, 3}));
    EXPECT_EQ(at(v, "i4").array.dtype, "<i4");
    EXPECT_EQ(at(v, "i4").array.data, (std::vector<double>{-7, 0, 7}));
    EXPECT_EQ(at(v, "f4").array.data, (std::vector<double>{1.5, -0.25}));
    const auto& cube = at(v, "cube_f").array;  // Fortran in the file, C order here: value = C index
    EXPECT_EQ(cube.shape, (std::vector<std::int64_t>{2, 3, 4}));
    ASSERT_EQ(cube.size(), 24u);
    for (int i = 0; i < 24; ++i) EXPECT_EQ(cube.data[i], i);
    EXPECT_TRUE(at(v, "zero_d").array.shape.empty());
    EXPECT_EQ(at(v, "zero_d").array.data, (std::vector<double>{4.25}));
    EXPECT_EQ(at(v, "empty_array").array.shape, (std::vector<std::int64_t>{0, 2}));
    EXPECT_TRUE(at(v, "empty_array").array.data.empty());
    EXPECT_EQ(at(v, "scalar_f8").kind, K::Float);
    EXPECT_EQ(at(v, "scalar_f8").number, 1.5);
    EXPECT_EQ(at(v, "scalar_i8").kind, K::Int);
    EXPECT_EQ(at(v, "scalar_i8").integer, -3);
    EXPECT_EQ(v.entries.back().first.kind, K::Int);  // a non-string key
    EXPECT_EQ(v.entries.back().first.integer, 7);
    EXPECT_EQ(v.entries.back().second.text, "int key");
  }
}

TEST(PickleReader, ForbiddenGlobalsAreRefusedWithTheirNameAndOffset) {
  EXPECT_THROW_MESSAGE(parse_pickle(fixture("evil_os_system.pkl"), "evil.pkl"),
                       "evil.pkl: byte 2 (GLOBAL): forbidden global 'posix.system'");
  EXPECT_THROW_MESSAGE(parse("\x80\x02" "cos\nsystem\n" "X\x02\x00\x00\x00ls\x85R."s), "forbidden global 'os.system'");
  EXPECT_THROW_MESSAGE(parse("\x80\x04\x8c\x08" "builtins\x8c\x04" "eval\x93."), "byte 18 (STACK_GLOBAL): forbidden global 'builtins.eval'");
  // numpy itself, beyond the reconstruction functions, is not trusted either
  EXPECT_THROW_MESSAGE(parse("\x80\x02" "cnumpy\nload\n."), "forbidden global 'numpy.load'");
}

TEST(PickleReader, EveryTruncationOfEveryFixtureIsAnError) {
  for (const char* name : {"traj_p2_f8.pkl", "traj_p3_f4.pkl", "traj_p4_yaw_col.pkl", "traj_p5_fortran.pkl",
                           "traj_p4_lists.pkl", "traj_p2_tuples.pkl", "misc_p2.pkl", "misc_p3.pkl", "misc_p4.pkl",
                           "misc_p5.pkl"}) {
    const Bytes full = fixture(name);
    for (std::size_t n = 0; n < full.size(); ++n) {
      const Bytes part(full.begin(), full.begin() + static_cast<std::ptrdiff_t>(n));
      try {
        parse_pickle(part, name);
        ADD_FAILURE() << name << " truncated to " << n << " bytes was accepted";
      } catch (const Error&) {
      }
    }
  }
}

TEST(PickleReader, MutatedFixturesNeverCrash) {
  // A small deterministic fuzz: every byte of some fixtures replaced by a few values. Each parse
  // either succeeds or throws relnwm::Error; anything else (or a sanitizer report) fails.
  int errors = 0, accepted = 0;
  for (const char* name : {"traj_p2_f8.pkl", "traj_p5_f8.pkl", "misc_p2.pkl", "misc_p4.pkl", "misc_p5.pkl"}) {
    const Bytes full = fixture(name);
    for (std::size_t i = 0; i < full.size(); ++i) {
      for (std::uint8_t x : {std::uint8_t{0x00}, std::uint8_t{0xFF}, std::uint8_t{0x7F}, static_cast<std::uint8_t>(full[i] ^ 1),
                             static_cast<std::uint8_t>(full[i] + 1)}) {
        Bytes m = full;
        m[i] = x;
        try {
          parse_pickle(m, name);
          ++accepted;
        } catch (const Error&) {
          ++errors;
        }
      }
    }
  }
  EXPECT_GT(errors, 0);
  EXPECT_GT(accepted, 0);  // changing array data bytes, say, is still a valid pickle
}

TEST(PickleReader, UnknownAndUnsupportedOpcodesAreNamed) {
  EXPECT_THROW_MESSAGE(parse("\x80\x02\xff."), "test.pkl: byte 2 (opcode): unknown opcode 0xff");
  EXPECT_THROW_MESSAGE(parse("\x80\x02I1\n."), "byte 2 (INT): opcode 0x49 is not supported");
  EXPECT_THROW_MESSAGE(parse("\x80\x05\x97."), "(NEXT_BUFFER)");
  EXPECT_THROW_MESSAGE(parse("\x80\x04\x8f."), "(EMPTY_SET)");
  EXPECT_THROW_MESSAGE(parse("\x80\x06N."), "unsupported protocol 6");
}

TEST(PickleReader, HugeDeclaredLengthsAreRefusedBeforeAllocating) {
  const std::string huge8 = "\xff\xff\xff\xff\xff\xff\xff\x7f";
  EXPECT_THROW_MESSAGE(parse("\x80\x04\x8d" + huge8 + "abc."), "byte 2 (BINUNICODE8): truncated: expected the string of 9223372036854775807 bytes, 4 left");
  EXPECT_THROW_MESSAGE(parse("\x80\x04\x8e" + huge8 + "abc."), "(BINBYTES8): truncated");
  EXPECT_THROW_MESSAGE(parse("\x80\x05\x96" + huge8 + "abc."), "(BYTEARRAY8): truncated");
  EXPECT_THROW_MESSAGE(parse("\x80\x02X\xff\xff\xff\xff" "abc."), "(BINUNICODE): truncated");
  EXPECT_THROW_MESSAGE(parse("\x80\x04\x95" + huge8 + "N."), "(FRAME): truncated: the frame declares");
  EXPECT_THROW_MESSAGE(parse("\x80\x02\x8b\xff\xff\xff\x7f."), "(LONG4): truncated");
}

// A protocol 4 pickle of one array as numpy writes it (_reconstruct + BUILD), with the parts to break.
std::string array_pickle(const std::string& shape_ops, const std::string& dtype, const std::string& data,
                         const std::string& order = "<", const std::string& fortran = "\x89") {
  std::string s = "\x80\x04";
  s += "\x8c\x15numpy.core.multiarray\x8c\x0c_reconstruct\x93";
  s += "\x8c\x05numpy\x8c\x07ndarray\x93K\x00\x85" "C\x01" "b\x87R"s;
  s += "(K\x01" + shape_ops;
  s += "\x8c\x05numpy\x8c\x05" "dtype\x93\x8c" + std::string(1, static_cast<char>(dtype.size())) + dtype + "\x89\x88\x87R";
  s += "(K\x03\x8c\x01" + order + "NNNJ\xff\xff\xff\xffJ\xff\xff\xff\xffK\x00tb"s;
  s += fortran;
  s += "B" + std::string(1, static_cast<char>(data.size() & 0xff)) + std::string(1, static_cast<char>(data.size() >> 8)) +
       std::string("\x00\x00", 2) + data;
  s += "tb.";
  return s;
}

std::string f8_bytes(std::initializer_list<double> values) {
  std::string s;
  for (double d : values) {
    char b[8];
    std::memcpy(b, &d, 8);
    s.append(b, 8);
  }
  return s;
}

TEST(PickleReader, ArraysAreCheckedAgainstTheirShapeAndDtype) {
  const std::string shape2 = std::string("K\x02\x85", 3);  // (2,)
  const auto ok = parse(array_pickle(shape2, "f8", f8_bytes({1.25, -3})));
  ASSERT_EQ(ok.kind, K::NdArray);
  EXPECT_EQ(ok.array.data, (std::vector<double>{1.25, -3}));

  EXPECT_THROW_MESSAGE(parse(array_pickle(shape2, "f8", f8_bytes({1.25, -3}).substr(0, 15))),
                       "(BUILD): array <f8 (2,) needs 16 bytes of data, found 15");
  EXPECT_THROW_MESSAGE(parse(array_pickle(shape2, "f8", f8_bytes({1.25, -3, 4}))), "needs 16 bytes of data, found 24");
  // a shape whose product overflows, or exceeds anything the input could hold, allocates nothing
  const std::string huge = std::string("J\xff\xff\xff\x7fJ\xff\xff\xff\x7f\x86", 11);
  EXPECT_THROW_MESSAGE(parse(array_pickle(huge, "f8", f8_bytes({1}))), "larger than the input could hold");
  const std::string overflow = std::string("\x8a\x08\xff\xff\xff\xff\xff\xff\xff\x7f\x8a\x08\xff\xff\xff\xff\xff\xff\xff\x7f\x86", 21);
  EXPECT_THROW_MESSAGE(parse(array_pickle(overflow, "f8", f8_bytes({1}))), "larger than the input could hold");
  EXPECT_THROW_MESSAGE(parse(array_pickle(std::string("J\xff\xff\xff\xff\x85", 6), "f8", "")),
                       "expected non-negative integers in the array shape");
  EXPECT_THROW_MESSAGE(parse(array_pickle(shape2, "c16", "")), "(REDUCE): unsupported dtype 'c16'");
  EXPECT_THROW_MESSAGE(parse(array_pickle(shape2, "O", "")), "unsupported dtype 'O'");
  EXPECT_THROW_MESSAGE(parse(array_pickle(shape2, "f8", f8_bytes({1, 2}), ">")), "big-endian dtype");
  EXPECT_THROW_MESSAGE(parse(array_pickle(shape2, "f8", f8_bytes({1, 2}), "<", "N")), "expected is_fortran as a bool");
}

TEST(PickleReader, ErrorsNameSourceOffsetAndExpectation) {
  EXPECT_THROW_MESSAGE(parse("\x80\x02t."), "test.pkl: byte 2 (TUPLE): expected a MARK before this opcode");
  EXPECT_THROW_MESSAGE(parse("\x80\x02\x85."), "byte 2 (TUPLE1): stack underflow: expected a tuple item");
  EXPECT_THROW_MESSAGE(parse("\x80\x02h\x07."), "byte 2 (BINGET): memo entry 7 was never stored");
  EXPECT_THROW_MESSAGE(parse("\x80\x02}(NNN" "u."), "(SETITEMS): expected key/value pairs, found an odd number");
  EXPECT_THROW_MESSAGE(parse("\x80\x02}]Ns."), "(SETITEM): unhashable dict key of type list");
  EXPECT_THROW_MESSAGE(parse("\x80\x02NNa."), "(APPEND): expected a list to append to, found None");
  EXPECT_THROW_MESSAGE(parse("\x80\x02N)R."), "(REDUCE): expected a global to call, found None");
  EXPECT_THROW_MESSAGE(parse("\x80\x04K\x01K\x02\x93."), "(STACK_GLOBAL): expected the global's name (str), found int");
  EXPECT_THROW_MESSAGE(parse("\x80\x02X\x02\x00\x00\x00\xc3\x28."s), "(BINUNICODE): invalid UTF-8");
  EXPECT_THROW_MESSAGE(parse("\x80\x02\x8a\x09\x00\x00\x00\x00\x00\x00\x00\x00\x01."s), "(LONG1): integer does not fit in 64 bits");
  EXPECT_THROW_MESSAGE(parse("\x80\x02NN."), "expected exactly one value on the stack at STOP, found 2");
  EXPECT_THROW_MESSAGE(parse("\x80\x02(N."), "a MARK is still open at STOP");
  EXPECT_THROW_MESSAGE(parse("\x80\x02N"), "byte 3 (opcode): truncated: expected an opcode");
  EXPECT_THROW_MESSAGE(parse(""), "byte 0 (opcode): truncated");
  EXPECT_THROW_MESSAGE(parse("\x80\x02" "cnumpy\ndtype\n."), "the result holds a global numpy.dtype");
  EXPECT_THROW_MESSAGE(load_pickle("/nonexistent/traj_data.pkl"), "/nonexistent/traj_data.pkl: cannot open");
}

TEST(PickleReader, SmallValues) {
  EXPECT_EQ(parse("\x80\x02\x8a\x08\x00\x00\x00\x00\x00\x00\x00\x80."s).integer, INT64_MIN);
  EXPECT_EQ(parse("\x80\x02\x8a\x09\x00\x00\x00\x00\x00\x00\x00\x80\xff."s).integer, INT64_MIN);  // sign byte
  EXPECT_EQ(parse("\x80\x02\x8a\x00."s).integer, 0);
  EXPECT_EQ(parse("\x80\x02\x8a\x01\xfe.").integer, -2);
  EXPECT_EQ(parse("\x80\x02G\x3f\xf8\x00\x00\x00\x00\x00\x00."s).number, 1.5);  // big-endian double
  // equal keys replace, as in a Python dict (True == 1)
  const auto d = parse("\x80\x02}(K\x01X\x01\x00\x00\x00" "a\x88X\x01\x00\x00\x00" "bu."s);
  ASSERT_EQ(d.entries.size(), 1u);
  EXPECT_EQ(d.entries[0].second.text, "b");
  // Python ignores bytes after STOP; so does this reader
  EXPECT_EQ(parse("\x80\x02N.garbage").kind, K::None);
  // POP and POP_MARK
  EXPECT_EQ(parse("\x80\x02NK\x01" "0(NN1.").kind, K::None);
}

TEST(PickleReader, NestingCyclesAndSharedReferencesAreBounded) {
  auto nested = [](int depth) {
    std::string s = "\x80\x04";
    for (int i = 0; i < depth; ++i) s += "]";
    for (int i = 1; i < depth; ++i) s += "a";
    return s + ".";
  };
  EXPECT_NO_THROW(parse(nested(100)));
  EXPECT_THROW_MESSAGE(parse(nested(200)), "nested deeper than 100");
  // a list that contains itself
  EXPECT_THROW_MESSAGE(parse("\x80\x04]\x94h\x00" "a."s), "nested deeper than 100");
  // "billion laughs": each list holds the previous one twice
  std::string laughs = "\x80\x04]K\x01" "a\x94" "0"s;
  for (int k = 1; k <= 60; ++k)
    laughs += "](h"s + static_cast<char>(k - 1) + "h"s + static_cast<char>(k - 1) + "e\x94" "0";
  laughs += "h"s + static_cast<char>(60) + ".";
  EXPECT_THROW_MESSAGE(parse(laughs), "shared references expand");
  // one array referenced many times
  std::string arr = array_pickle(std::string("K\x40\x85", 3), "f8", std::string(512, '\0'));
  arr.pop_back();  // the STOP
  std::string many = arr + "\x94" "0](";  // memo 0 holds the array (array_pickle memoises nothing else)
  for (int i = 0; i < 200; ++i) many += std::string("h\x00", 2);
  many += "e.";
  EXPECT_THROW_MESSAGE(parse(many), "arrays hold more elements than the input has bytes");
  PickleLimits tight;
  tight.max_objects = 10;
  EXPECT_THROW_MESSAGE(parse_pickle(bytes_of("\x80\x02](" + std::string(12 * 2, 'K') + "e."), "t.pkl", tight),
                       "more than 10 objects");
}

}  // namespace
}  // namespace relnwm::robot
