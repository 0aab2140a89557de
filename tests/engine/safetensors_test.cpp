// Tests for engine/safetensors.cpp
#include "engine/safetensors.hpp"

#include <gtest/gtest.h>

#include <bit>
#include <cctype>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <string>
#include <vector>

#include "engine/core/error.hpp"
#include "engine/float16.hpp"
#include "tests/test_util.hpp"

namespace relnwm::engine {
namespace {

namespace fs = std::filesystem;
using Bytes = std::vector<std::uint8_t>;

// The shared helper, with the one exception type the reader may throw.
#define EXPECT_THROW_MESSAGE(stmt, substring) RELNWM_EXPECT_THROW_MESSAGE(stmt, ::relnwm::Error, substring)

// A safetensors file with the given header text (not padded) and data buffer.
Bytes make_file(const std::string& header, const Bytes& data = {}) {
  Bytes out;
  for (int i = 0; i < 8; ++i) out.push_back(static_cast<std::uint8_t>(static_cast<std::uint64_t>(header.size()) >> (8 * i)));
  out.insert(out.end(), header.begin(), header.end());
  out.insert(out.end(), data.begin(), data.end());
  return out;
}

SafetensorsFile parse(const std::string& header, const Bytes& data = {}) {
  return SafetensorsFile::from_bytes(make_file(header, data), "model.safetensors");
}

using test::TempDir;

void write_bytes(const std::string& path, const Bytes& bytes) {
  std::ofstream out(path, std::ios::binary);
  out.write(reinterpret_cast<const char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
}

Bytes read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return Bytes(std::istreambuf_iterator<char>(in), {});
}

std::uint64_t header_length(const Bytes& file) {
  std::uint64_t n = 0;
  for (int i = 7; i >= 0; --i) n = (n << 8) | file[static_cast<std::size_t>(i)];
  return n;
}

const std::string kOneTensor = R"({"w":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}})";
const Bytes kEightBytes(8, 0);

// --- round trips -------------------------------------------------------------------------------

TEST(Safetensors, RoundTripsF32) {
  const std::vector<float> a = {1.0f, -2.5f, 3.25f, 1e-30f, -0.0f, INFINITY};
  const std::vector<float> b = {42.0f};
  const TensorToWrite tensors[] = {{"b.bias", {1}, b, DType::F32}, {"a.weight", {2, 3}, a, DType::F32}};
  const SafetensorsFile f = SafetensorsFile::from_bytes(serialize_safetensors(tensors, {}), "mem");
  ASSERT_EQ(f.tensors().size(), 2u);
  EXPECT_EQ(f.tensors()[0].name, "a.weight");  // sorted by name
  EXPECT_EQ(f.tensors()[1].name, "b.bias");
  const TensorInfo* t = f.find("a.weight");
  ASSERT_NE(t, nullptr);
  EXPECT_EQ(t->dtype, DType::F32);
  EXPECT_EQ(t->shape_str(), "[2,3]");
  EXPECT_EQ(t->numel(), 6);
  EXPECT_EQ(t->begin, 0u);  // written in name order with contiguous offsets
  EXPECT_EQ(t->end, 24u);
  EXPECT_EQ(f.find("b.bias")->begin, 24u);
  const std::vector<float> got = f.read_f32("a.weight");
  ASSERT_EQ(got.size(), a.size());
  for (std::size_t i = 0; i < a.size(); ++i) EXPECT_EQ(std::bit_cast<std::uint32_t>(got[i]), std::bit_cast<std::uint32_t>(a[i]));
  EXPECT_EQ(f.read_f32("b.bias"), b);
  EXPECT_TRUE(f.metadata().empty());
  EXPECT_EQ(f.find("missing"), nullptr);
}

TEST(Safetensors, RoundTripsF16AndBF16WithRounding) {
  const std::vector<float> values = {1.0f, 0.1f, -3.14159265f, 65504.0f, 1e-7f, 70000.0f};
  const TensorToWrite tensors[] = {{"half", {6}, values, DType::F16}, {"brain", {3, 2}, values, DType::BF16}};
  const SafetensorsFile f = SafetensorsFile::from_bytes(serialize_safetensors(tensors, {}), "mem");
  EXPECT_EQ(f.find("half")->dtype, DType::F16);
  EXPECT_EQ(f.find("half")->end - f.find("half")->begin, 12u);
  EXPECT_EQ(f.find("brain")->dtype, DType::BF16);
  const std::vector<float> half = f.read_f32("half");
  const std::vector<float> brain = f.read_f32("brain");
  for (std::size_t i = 0; i < values.size(); ++i) {
    EXPECT_EQ(half[i], f16_to_f32(f32_to_f16(values[i]))) << i;
    EXPECT_EQ(brain[i], round_to_bf16(values[i])) << i;
  }
  EXPECT_EQ(half[5], INFINITY);  // overflow
  const auto raw = f.raw(*f.find("half"));
  EXPECT_EQ(raw[0], 0x00);  // 1.0 = 0x3c00, little-endian
  EXPECT_EQ(raw[1], 0x3c);
}

TEST(Safetensors, RoundTripsMetadata) {
  const std::vector<float> v = {1.0f};
  const TensorToWrite tensors[] = {{"x", {1}, v, DType::F32}};
  const std::map<std::string, std::string> metadata = {{"format", "pt"}, {"producer", "relnwm \"test\" ü"}};
  const Bytes bytes = serialize_safetensors(tensors, metadata);
  EXPECT_NE(std::string(bytes.begin(), bytes.end()).find("__metadata__"), std::string::npos);
  const SafetensorsFile f = SafetensorsFile::from_bytes(bytes, "mem");
  EXPECT_EQ(f.metadata(), metadata);
  EXPECT_EQ(f.tensors().size(), 1u);  // __metadata__ is not a tensor
  const Bytes without = serialize_safetensors(tensors, {});
  EXPECT_EQ(std::string(without.begin(), without.end()).find("__metadata__"), std::string::npos);
}

TEST(Safetensors, RoundTripsScalarAndEmptyTensors) {
  const std::vector<float> scalar = {7.5f};
  const TensorToWrite tensors[] = {
      {"scalar", {}, scalar, DType::F32}, {"empty", {0, 3}, {}, DType::F16}, {"none", {0}, {}, DType::F32}};
  const SafetensorsFile f = SafetensorsFile::from_bytes(serialize_safetensors(tensors, {}), "mem");
  const TensorInfo* s = f.find("scalar");
  ASSERT_NE(s, nullptr);
  EXPECT_TRUE(s->shape.empty());
  EXPECT_EQ(s->shape_str(), "[]");
  EXPECT_EQ(s->numel(), 1);
  EXPECT_EQ(f.read_f32("scalar"), scalar);
  const TensorInfo* e = f.find("empty");
  ASSERT_NE(e, nullptr);
  EXPECT_EQ(e->shape_str(), "[0,3]");
  EXPECT_EQ(e->numel(), 0);
  EXPECT_EQ(e->begin, e->end);
  EXPECT_TRUE(f.read_f32("empty").empty());
  EXPECT_TRUE(f.raw(*e).empty());
  EXPECT_TRUE(f.read_f32("none").empty());
}

TEST(Safetensors, RoundTripsManyTensors) {
  std::vector<std::vector<float>> data;
  for (int i = 0; i < 300; ++i) data.emplace_back(static_cast<std::size_t>(i % 7), static_cast<float>(i % 200));  // exact in BF16
  std::vector<TensorToWrite> tensors;
  for (int i = 0; i < 300; ++i) {
    tensors.push_back({"blocks." + std::to_string(i) + ".w", {i % 7}, data[static_cast<std::size_t>(i)],
                       i % 3 == 0 ? DType::F32 : i % 3 == 1 ? DType::F16 : DType::BF16});
  }
  const SafetensorsFile f = SafetensorsFile::from_bytes(serialize_safetensors(tensors, {}), "mem");
  ASSERT_EQ(f.tensors().size(), 300u);
  for (std::size_t i = 1; i < f.tensors().size(); ++i) EXPECT_LT(f.tensors()[i - 1].name, f.tensors()[i].name);
  for (int i = 0; i < 300; ++i) {
    EXPECT_EQ(f.read_f32("blocks." + std::to_string(i) + ".w"), data[static_cast<std::size_t>(i)]) << i;
  }
}

TEST(Safetensors, DataStartsEightByteAligned) {
  for (int length = 1; length <= 16; ++length) {
    const std::vector<float> v = {1.0f};
    const TensorToWrite tensors[] = {{std::string(static_cast<std::size_t>(length), 'n'), {1}, v, DType::F32}};
    const Bytes bytes = serialize_safetensors(tensors, {});
    const std::uint64_t n = header_length(bytes);
    EXPECT_EQ((8 + n) % 8, 0u) << length;
    EXPECT_EQ(bytes.size(), 8 + n + 4);
    // The padding is spaces after the JSON object.
    const std::string header(bytes.begin() + 8, bytes.begin() + 8 + static_cast<std::ptrdiff_t>(n));
    EXPECT_EQ(header.find_last_not_of(' '), header.rfind('}'));
  }
}

TEST(Safetensors, ReadsEveryRecognisedDtype) {
  const std::string header = R"({"f64":{"dtype":"F64","shape":[1],"data_offsets":[0,8]},)"
                             R"("i64":{"dtype":"I64","shape":[1],"data_offsets":[8,16]},)"
                             R"("i32":{"dtype":"I32","shape":[1],"data_offsets":[16,20]},)"
                             R"("f32":{"dtype":"F32","shape":[1],"data_offsets":[20,24]},)"
                             R"("i16":{"dtype":"I16","shape":[1],"data_offsets":[24,26]},)"
                             R"("f16":{"dtype":"F16","shape":[1],"data_offsets":[26,28]},)"
                             R"("bf16":{"dtype":"BF16","shape":[1],"data_offsets":[28,30]},)"
                             R"("i8":{"dtype":"I8","shape":[1],"data_offsets":[30,31]},)"
                             R"("u8":{"dtype":"U8","shape":[1],"data_offsets":[31,32]},)"
                             R"("bool":{"dtype":"BOOL","shape":[1],"data_offsets":[32,33]}})";
  Bytes data(33, 0);
  const float one = 1.0f;
  std::memcpy(data.data() + 20, &one, 4);
  data[27] = 0x3c;  // F16 1.0
  data[29] = 0x3f;  // BF16 1.0 = 0x3f80
  data[28] = 0x80;
  data[31] = 200;
  const SafetensorsFile f = parse(header, data);
  ASSERT_EQ(f.tensors().size(), 10u);
  for (const TensorInfo& t : f.tensors()) {
    EXPECT_EQ(t.end - t.begin, dtype_size(t.dtype)) << t.name;
    std::string lower(dtype_name(t.dtype));
    for (char& c : lower) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    EXPECT_EQ(lower, t.name);
  }
  EXPECT_EQ(f.read_f32("f32"), std::vector<float>{1.0f});
  EXPECT_EQ(f.read_f32("f16"), std::vector<float>{1.0f});
  EXPECT_EQ(f.read_f32("bf16"), std::vector<float>{1.0f});
  EXPECT_EQ(f.raw(*f.find("u8"))[0], 200);
  EXPECT_THROW_MESSAGE(f.read_f32("i64"), "tensor 'i64': has dtype I64; only F32, F16 and BF16");
  EXPECT_THROW_MESSAGE(f.read_f32("bool"), "dtype BOOL");
}

TEST(Safetensors, ReadErrorsNameTheTensor) {
  const SafetensorsFile f = parse(kOneTensor, kEightBytes);
  EXPECT_THROW_MESSAGE(f.read_f32("nope"), "model.safetensors: no tensor named 'nope'");
  std::vector<float> wrong(3);
  EXPECT_THROW_MESSAGE(f.read_f32(*f.find("w"), wrong), "tensor 'w': has 2 elements but the output holds 3");
}

TEST(Safetensors, AcceptsNullMetadataAndUnalignedData) {
  // Other writers need not pad the header; the reader copies, so alignment does not matter.
  const SafetensorsFile f = parse(R"({"__metadata__":null,"w":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}})",
                                  {0, 0, 0x80, 0x3f});
  EXPECT_TRUE(f.metadata().empty());
  EXPECT_EQ(f.read_f32("w"), std::vector<float>{1.0f});
}

// --- writer ------------------------------------------------------------------------------------

TEST(SafetensorsWriter, RejectsBadInput) {
  const std::vector<float> three(3);
  const TensorToWrite mismatch[] = {{"w", {2, 2}, three, DType::F32}};
  EXPECT_THROW_MESSAGE(serialize_safetensors(mismatch, {}), "tensor 'w': shape [2,2] does not match the 3 floats");
  const TensorToWrite negative[] = {{"w", {-1, 3}, three, DType::F32}};
  EXPECT_THROW_MESSAGE(serialize_safetensors(negative, {}), "tensor 'w': shape [-1,3]");
  const TensorToWrite twice[] = {{"w", {3}, three, DType::F32}, {"w", {3}, three, DType::F16}};
  EXPECT_THROW_MESSAGE(serialize_safetensors(twice, {}), "tensor 'w': written twice");
  const TensorToWrite integer[] = {{"w", {3}, three, DType::I64}};
  EXPECT_THROW_MESSAGE(serialize_safetensors(integer, {}), "cannot write dtype I64");
  const TensorToWrite reserved[] = {{"__metadata__", {3}, three, DType::F32}};
  EXPECT_THROW_MESSAGE(serialize_safetensors(reserved, {}), "reserved");
  const TensorToWrite bad_utf8[] = {{"\xff", {3}, three, DType::F32}};
  EXPECT_THROW_MESSAGE(serialize_safetensors(bad_utf8, {}), "not valid UTF-8");
}

TEST(SafetensorsWriter, WritesAFileThatOpens) {
  TempDir dir;
  const std::string path = dir.file("model.safetensors");
  const std::vector<float> v = {1.0f, 2.0f, 3.0f};
  const TensorToWrite tensors[] = {{"w", {3}, v, DType::F32}};
  write_safetensors(path, tensors, {{"format", "pt"}});
  EXPECT_EQ(read_bytes(path), serialize_safetensors(tensors, {{"format", "pt"}}));
  const SafetensorsFile f = SafetensorsFile::open(path);
  EXPECT_EQ(f.source(), path);
  EXPECT_EQ(f.read_f32("w"), v);
  EXPECT_EQ(f.metadata().at("format"), "pt");
  // Overwriting replaces the file, and no temporary file is left behind.
  const std::vector<float> w = {9.0f};
  const TensorToWrite other[] = {{"u", {1}, w, DType::BF16}};
  write_safetensors(path, other, {});
  EXPECT_EQ(SafetensorsFile::open(path).read_f32("u"), w);
  EXPECT_EQ(std::distance(fs::directory_iterator(dir.path()), fs::directory_iterator()), 1);
}

TEST(SafetensorsWriter, FailedWriteLeavesTargetUnchanged) {
  TempDir dir;
  const std::vector<float> v = {1.0f};
  const TensorToWrite tensors[] = {{"w", {1}, v, DType::F32}};

  const std::string missing = dir.file("no/such/dir/model.safetensors");
  EXPECT_THROW_MESSAGE(write_safetensors(missing, tensors, {}), missing);
  EXPECT_FALSE(fs::exists(dir.path() / "no"));

  // Invalid data is rejected before the existing file is touched.
  const std::string path = dir.file("model.safetensors");
  write_bytes(path, {'o', 'l', 'd'});
  const TensorToWrite bad[] = {{"w", {2}, v, DType::F32}};
  EXPECT_THROW_MESSAGE(write_safetensors(path, bad, {}), path + ": tensor 'w'");
  EXPECT_EQ(read_bytes(path), (Bytes{'o', 'l', 'd'}));

  // rename() cannot replace a directory: the failure names the path and removes the temporary.
  const std::string target_dir = dir.file("taken");
  fs::create_directory(target_dir);
  EXPECT_THROW_MESSAGE(write_safetensors(target_dir, tensors, {}), target_dir + ": cannot rename");
  EXPECT_TRUE(fs::is_directory(target_dir));
  EXPECT_EQ(std::distance(fs::directory_iterator(dir.path()), fs::directory_iterator()), 2);
}

// --- open() ------------------------------------------------------------------------------------

TEST(SafetensorsOpen, MissingFile) {
  TempDir dir;
  const std::string path = dir.file("absent.safetensors");
  EXPECT_THROW_MESSAGE(SafetensorsFile::open(path), path + ": cannot open: No such file");
}

TEST(SafetensorsOpen, Directory) {
  TempDir dir;
  EXPECT_THROW_MESSAGE(SafetensorsFile::open(dir.path().string()), "is a directory");
}

TEST(SafetensorsOpen, EmptyFile) {
  TempDir dir;
  const std::string path = dir.file("empty.safetensors");
  write_bytes(path, {});
  EXPECT_THROW_MESSAGE(SafetensorsFile::open(path), path + ": file has 0 bytes");
}

TEST(SafetensorsOpen, FileTruncatedInTheData) {
  TempDir dir;
  const std::string path = dir.file("cut.safetensors");
  const std::vector<float> v(100, 1.0f);
  const TensorToWrite tensors[] = {{"a", {100}, v, DType::F32}, {"norm.weight", {100}, v, DType::F32}};
  Bytes bytes = serialize_safetensors(tensors, {});
  bytes.erase(bytes.end() - 300, bytes.end());  // "a" is whole, "norm.weight" [400,800] is cut to 100 bytes
  write_bytes(path, bytes);
  EXPECT_THROW_MESSAGE(SafetensorsFile::open(path),
                       path + ": tensor 'norm.weight': data_offsets [400,800] exceed the data buffer (500 bytes)");
}

// --- malformed files: one test per check -------------------------------------------------------

TEST(SafetensorsMalformed, ShorterThanEightBytes) {
  EXPECT_THROW_MESSAGE(SafetensorsFile::from_bytes({1, 0, 0}, "tiny.safetensors"),
                       "tiny.safetensors: file has 3 bytes, fewer than the 8-byte header length");
}

TEST(SafetensorsMalformed, HeaderLengthBeyondFile) {
  Bytes bytes = make_file("{}");
  bytes[0] = 50;
  EXPECT_THROW_MESSAGE(SafetensorsFile::from_bytes(bytes, "f"), "f: header length 50 exceeds the file (10 bytes)");
}

TEST(SafetensorsMalformed, HeaderLengthOver100MB) {
  Bytes bytes = make_file("{}");
  for (int i = 0; i < 8; ++i) bytes[static_cast<std::size_t>(i)] = 0xff;  // 2^64 - 1: no overflow in 8 + N
  EXPECT_THROW_MESSAGE(SafetensorsFile::from_bytes(bytes, "f"), "exceeds the 100 MB limit");
  bytes = make_file("{}");
  const std::uint64_t n = 100'000'001;
  for (int i = 0; i < 8; ++i) bytes[static_cast<std::size_t>(i)] = static_cast<std::uint8_t>(n >> (8 * i));
  EXPECT_THROW_MESSAGE(SafetensorsFile::from_bytes(bytes, "f"), "header length 100000001 exceeds the 100 MB limit");
}

TEST(SafetensorsMalformed, HeaderNotJson) {
  EXPECT_THROW_MESSAGE(parse(R"({"w": {"dtype": )"), "model.safetensors: header is not valid JSON");
  EXPECT_THROW_MESSAGE(parse(""), "header is not valid JSON");
}

TEST(SafetensorsMalformed, HeaderNotUtf8) {
  EXPECT_THROW_MESSAGE(parse("{\"w\xff\":{\"dtype\":\"F32\",\"shape\":[0],\"data_offsets\":[0,0]}}"),
                       "header is not valid JSON");
}

TEST(SafetensorsMalformed, HeaderNotAnObject) {
  EXPECT_THROW_MESSAGE(parse("[1, 2]"), "model.safetensors: header is not a JSON object");
}

TEST(SafetensorsMalformed, TensorEntryNotAnObject) {
  EXPECT_THROW_MESSAGE(parse(R"({"w": [0, 8]})", kEightBytes), "tensor 'w': entry is not a JSON object");
}

TEST(SafetensorsMalformed, MissingField) {
  EXPECT_THROW_MESSAGE(parse(R"({"w":{"dtype":"F32","data_offsets":[0,8]}})", kEightBytes),
                       "tensor 'w': missing field 'shape'");
}

TEST(SafetensorsMalformed, ExtraField) {
  EXPECT_THROW_MESSAGE(parse(R"({"w":{"dtype":"F32","shape":[2],"data_offsets":[0,8],"stride":[1]}})", kEightBytes),
                       "tensor 'w': unknown field 'stride'");
}

TEST(SafetensorsMalformed, UnknownDtype) {
  EXPECT_THROW_MESSAGE(parse(R"({"w":{"dtype":"F8_E4M3","shape":[8],"data_offsets":[0,8]}})", kEightBytes),
                       "tensor 'w': unknown dtype 'F8_E4M3'");
  EXPECT_THROW_MESSAGE(parse(R"({"w":{"dtype":4,"shape":[2],"data_offsets":[0,8]}})", kEightBytes),
                       "tensor 'w': dtype is not a string");
}

TEST(SafetensorsMalformed, ShapeNotAnArray) {
  EXPECT_THROW_MESSAGE(parse(R"({"w":{"dtype":"F32","shape":2,"data_offsets":[0,8]}})", kEightBytes),
                       "tensor 'w': shape is not an array");
}

TEST(SafetensorsMalformed, ShapeNegative) {
  EXPECT_THROW_MESSAGE(parse(R"({"w":{"dtype":"F32","shape":[-2],"data_offsets":[0,8]}})", kEightBytes),
                       "tensor 'w': shape must hold non-negative integers, got -2");
}

TEST(SafetensorsMalformed, ShapeNotIntegers) {
  EXPECT_THROW_MESSAGE(parse(R"({"w":{"dtype":"F32","shape":[2.0],"data_offsets":[0,8]}})", kEightBytes),
                       "tensor 'w': shape must hold non-negative integers, got 2.0");
  EXPECT_THROW_MESSAGE(parse(R"({"w":{"dtype":"F32","shape":["2"],"data_offsets":[0,8]}})", kEightBytes),
                       "tensor 'w': shape must hold non-negative integers");
  // Above INT64_MAX, so it cannot be stored in TensorInfo::shape.
  EXPECT_THROW_MESSAGE(parse(R"({"w":{"dtype":"F32","shape":[9223372036854775808],"data_offsets":[0,8]}})",
                             kEightBytes),
                       "tensor 'w': shape must hold non-negative integers");
}

TEST(SafetensorsMalformed, DataOffsetsNotTwoIntegers) {
  EXPECT_THROW_MESSAGE(parse(R"({"w":{"dtype":"F32","shape":[2],"data_offsets":[0,4,8]}})", kEightBytes),
                       "tensor 'w': data_offsets must be two non-negative integers");
  EXPECT_THROW_MESSAGE(parse(R"({"w":{"dtype":"F32","shape":[2],"data_offsets":{"begin":0}}})", kEightBytes),
                       "tensor 'w': data_offsets must be two non-negative integers");
  EXPECT_THROW_MESSAGE(parse(R"({"w":{"dtype":"F32","shape":[2],"data_offsets":[0,8.5]}})", kEightBytes),
                       "tensor 'w': data_offsets must be two non-negative integers");
}

TEST(SafetensorsMalformed, DataOffsetsNegative) {
  EXPECT_THROW_MESSAGE(parse(R"({"w":{"dtype":"F32","shape":[2],"data_offsets":[-8,0]}})", kEightBytes),
                       "tensor 'w': data_offsets must be two non-negative integers");
}

TEST(SafetensorsMalformed, DataOffsetsBeginAfterEnd) {
  EXPECT_THROW_MESSAGE(parse(R"({"w":{"dtype":"F32","shape":[2],"data_offsets":[8,0]}})", kEightBytes),
                       "tensor 'w': data_offsets [8,0] begin after end");
}

TEST(SafetensorsMalformed, OffsetsOutsideTheDataBuffer) {
  EXPECT_THROW_MESSAGE(parse(R"({"norm.weight":{"dtype":"F32","shape":[25],"data_offsets":[0,100]}})", Bytes(96)),
                       "model.safetensors: tensor 'norm.weight': data_offsets [0,100] exceed the data buffer (96 bytes)");
  // Near 2^64, where begin + size would wrap.
  EXPECT_THROW_MESSAGE(
      parse(R"({"w":{"dtype":"U8","shape":[8],"data_offsets":[18446744073709551608,18446744073709551615]}})",
            kEightBytes),
      "tensor 'w': data_offsets [18446744073709551608,18446744073709551615] exceed the data buffer (8 bytes)");
}

TEST(SafetensorsMalformed, OverlappingTensors) {
  EXPECT_THROW_MESSAGE(parse(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},)"
                             R"("b":{"dtype":"F32","shape":[2],"data_offsets":[4,12]}})",
                             Bytes(12)),
                       "tensors 'a' [0,8] and 'b' [4,12] overlap");
  // An empty tensor inside another one also breaks the exact tiling the reference requires.
  EXPECT_THROW_MESSAGE(parse(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},)"
                             R"("b":{"dtype":"F32","shape":[0],"data_offsets":[4,4]}})",
                             kEightBytes),
                       "tensors 'a' [0,8] and 'b' [4,4] overlap");
}

TEST(SafetensorsMalformed, SizeDoesNotMatchShape) {
  EXPECT_THROW_MESSAGE(parse(R"({"w":{"dtype":"F16","shape":[2,3],"data_offsets":[0,8]}})", kEightBytes),
                       "tensor 'w': shape [2,3] of F16 needs 12 bytes but data_offsets [0,8] hold 8");
}

TEST(SafetensorsMalformed, ShapeProductOverflows) {
  // 2^32 * 2^32 wraps to 0 in 64 bits and would "match" an empty tensor.
  EXPECT_THROW_MESSAGE(parse(R"({"w":{"dtype":"F32","shape":[4294967296,4294967296],"data_offsets":[0,0]}})"),
                       "tensor 'w': shape [4294967296,4294967296] has too many elements (overflow)");
  // Fits in 64 bits as a count, but not once multiplied by the element size.
  EXPECT_THROW_MESSAGE(parse(R"({"w":{"dtype":"F64","shape":[4611686018427387904],"data_offsets":[0,0]}})"),
                       "tensor 'w': shape [4611686018427387904] has too many elements (overflow)");
}

TEST(SafetensorsMalformed, DuplicateTensorName) {
  EXPECT_THROW_MESSAGE(parse(R"({"w":{"dtype":"F32","shape":[1],"data_offsets":[0,4]},)"
                             R"("w":{"dtype":"F32","shape":[1],"data_offsets":[4,8]}})",
                             kEightBytes),
                       "model.safetensors: duplicate tensor name 'w'");
  EXPECT_THROW_MESSAGE(parse(R"({"w":{"dtype":"F32","dtype":"F16","shape":[2],"data_offsets":[0,8]}})", kEightBytes),
                       "duplicate key 'dtype'");
}

TEST(SafetensorsMalformed, DataNotFullyCovered) {
  EXPECT_THROW_MESSAGE(parse(R"({"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]},)"
                             R"("b":{"dtype":"F32","shape":[1],"data_offsets":[8,12]}})",
                             Bytes(14)),
                       "model.safetensors: data buffer has 6 bytes not covered by any tensor");
  EXPECT_THROW_MESSAGE(parse("{}", Bytes(3)), "data buffer has 3 bytes not covered by any tensor");
}

TEST(SafetensorsMalformed, MetadataNotAnObject) {
  EXPECT_THROW_MESSAGE(parse(R"({"__metadata__":["format","pt"]})"), "model.safetensors: __metadata__ is not a JSON object");
}

TEST(SafetensorsMalformed, MetadataValueNotAString) {
  EXPECT_THROW_MESSAGE(parse(R"({"__metadata__":{"format":"pt","epoch":3}})"),
                       "model.safetensors: __metadata__ value of 'epoch' is not a string");
}

}  // namespace
}  // namespace relnwm::engine
