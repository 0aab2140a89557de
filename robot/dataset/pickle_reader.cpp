#include "robot/dataset/pickle_reader.hpp"

#include <bit>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <deque>
#include <fstream>
#include <limits>
#include <memory>
#include <optional>
#include <unordered_map>

#include "engine/core/error.hpp"

namespace relnwm::robot {

PickleValue::PickleValue() = default;
PickleValue::PickleValue(const PickleValue&) = default;
PickleValue::PickleValue(PickleValue&&) noexcept = default;
PickleValue& PickleValue::operator=(const PickleValue&) = default;
PickleValue& PickleValue::operator=(PickleValue&&) noexcept = default;
PickleValue::~PickleValue() = default;
namespace {

// Array elements are copied with memcpy, which matches numpy's little-endian data only on a
// little-endian host (all we build for).
static_assert(std::endian::native == std::endian::little, "the pickle reader assumes little-endian");

// The globals numpy's pickles name, interpreted here. Nothing is ever looked up or called.
enum class Callable { Reconstruct, NdarrayType, DtypeType, FromBuffer, Scalar, CodecsEncode, BytesType };

struct Global {
  const char* module;
  const char* name;
  Callable callable;
};

// numpy 2 renamed numpy.core to numpy._core and writes the new names; both are accepted.
constexpr Global kGlobals[] = {
    {"numpy.core.multiarray", "_reconstruct", Callable::Reconstruct},
    {"numpy._core.multiarray", "_reconstruct", Callable::Reconstruct},
    {"numpy.core.multiarray", "scalar", Callable::Scalar},
    {"numpy._core.multiarray", "scalar", Callable::Scalar},
    {"numpy.core.numeric", "_frombuffer", Callable::FromBuffer},
    {"numpy._core.numeric", "_frombuffer", Callable::FromBuffer},
    {"numpy", "ndarray", Callable::NdarrayType},
    {"numpy", "dtype", Callable::DtypeType},
    {"_codecs", "encode", Callable::CodecsEncode},
    // Protocol 2 writes an empty bytes object as bytes() (`__builtin__` after fix_imports).
    {"__builtin__", "bytes", Callable::BytesType},
    {"builtins", "bytes", Callable::BytesType},
};

const char* callable_name(Callable c) {
  switch (c) {
    case Callable::Reconstruct: return "numpy.core.multiarray._reconstruct";
    case Callable::NdarrayType: return "numpy.ndarray";
    case Callable::DtypeType: return "numpy.dtype";
    case Callable::FromBuffer: return "numpy.core.numeric._frombuffer";
    case Callable::Scalar: return "numpy.core.multiarray.scalar";
    case Callable::CodecsEncode: return "_codecs.encode";
    case Callable::BytesType: return "builtins.bytes";
  }
  return "?";
}

// A numeric element type: kind 'f' (float), 'i' (signed), 'u' (unsigned) or 'b' (bool), and size.
struct ElemType {
  char kind = 'f';
  int size = 8;
  char order = '<';  // '<' or '|' (one byte); big-endian is refused when it is declared

  std::string name() const { return std::string(1, size == 1 ? '|' : '<') + kind + std::to_string(size); }
};

std::optional<ElemType> parse_elem_type(std::string_view s) {
  ElemType t;
  if (!s.empty() && (s[0] == '<' || s[0] == '=' || s[0] == '|' || s[0] == '>')) {
    t.order = s[0] == '>' ? '>' : '<';
    s.remove_prefix(1);
  }
  if (s.size() != 2) return std::nullopt;
  t.kind = s[0];
  t.size = s[1] - '0';
  const bool ok = (t.kind == 'f' && (t.size == 4 || t.size == 8)) ||
                  ((t.kind == 'i' || t.kind == 'u') && (t.size == 1 || t.size == 2 || t.size == 4 || t.size == 8)) ||
                  (t.kind == 'b' && t.size == 1);
  if (!ok) return std::nullopt;
  return t;
}

double read_element(const std::uint8_t* p, const ElemType& t) {
  switch (t.kind) {
    case 'f':
      if (t.size == 4) {
        float f;
        std::memcpy(&f, p, 4);
        return f;
      } else {
        double d;
        std::memcpy(&d, p, 8);
        return d;
      }
    case 'b': return *p ? 1.0 : 0.0;
    case 'u': {
      std::uint64_t u = 0;
      std::memcpy(&u, p, static_cast<std::size_t>(t.size));
      return static_cast<double>(u);
    }
    default: {
      std::uint64_t u = 0;
      std::memcpy(&u, p, static_cast<std::size_t>(t.size));
      const int shift = 64 - 8 * t.size;  // sign-extend
      return static_cast<double>(static_cast<std::int64_t>(u << shift) >> shift);
    }
  }
}

enum class NodeKind { None, Bool, Int, Float, String, Bytes, List, Tuple, Dict, Array, Dtype, Global };

// An object while unpickling. Containers hold pointers into the arena, so the memo shares objects
// as Python does (a list is memoised before its APPENDS fill it).
struct Node {
  NodeKind kind = NodeKind::None;
  std::size_t offset = 0;  // of the opcode that made it, for errors
  bool boolean = false;
  std::int64_t integer = 0;
  double number = 0;
  std::string text;
  std::vector<Node*> items;  // List, Tuple; Dict: key, value, key, value, ...
  Callable callable = Callable::Reconstruct;
  // Array and Dtype
  ElemType elem;
  bool built = false;  // Array: has its data (BUILD or _frombuffer); Dtype: byte order known
  std::vector<std::int64_t> shape;
  std::vector<double> data;
};

const char* node_kind_name(NodeKind k) {
  switch (k) {
    case NodeKind::None: return "None";
    case NodeKind::Bool: return "bool";
    case NodeKind::Int: return "int";
    case NodeKind::Float: return "float";
    case NodeKind::String: return "str";
    case NodeKind::Bytes: return "bytes";
    case NodeKind::List: return "list";
    case NodeKind::Tuple: return "tuple";
    case NodeKind::Dict: return "dict";
    case NodeKind::Array: return "numpy.ndarray";
    case NodeKind::Dtype: return "numpy.dtype";
    case NodeKind::Global: return "global";
  }
  return "?";
}

std::string describe(const Node* n) {
  std::string s = node_kind_name(n->kind);
  if (n->kind == NodeKind::Global) s += " " + std::string(callable_name(n->callable));
  return s;
}

// Decodes UTF-8 as Python's 'utf-8' with 'surrogatepass' (which the pickler uses), calling
// `emit(code_point)` for each character. False on malformed input.
template <class Emit>
bool decode_utf8(std::string_view s, Emit emit) {
  std::size_t i = 0;
  while (i < s.size()) {
    const auto c = static_cast<unsigned char>(s[i]);
    int len = 0;
    std::uint32_t cp = 0;
    if (c < 0x80) {
      len = 1, cp = c;
    } else if ((c & 0xE0) == 0xC0) {
      len = 2, cp = c & 0x1F;
    } else if ((c & 0xF0) == 0xE0) {
      len = 3, cp = c & 0x0F;
    } else if ((c & 0xF8) == 0xF0) {
      len = 4, cp = c & 0x07;
    } else {
      return false;
    }
    if (s.size() - i < static_cast<std::size_t>(len)) return false;
    for (int k = 1; k < len; ++k) {
      const auto cc = static_cast<unsigned char>(s[i + static_cast<std::size_t>(k)]);
      if ((cc & 0xC0) != 0x80) return false;
      cp = (cp << 6) | (cc & 0x3F);
    }
    constexpr std::uint32_t kMin[] = {0, 0, 0x80, 0x800, 0x10000};
    if (cp < kMin[len] || cp > 0x10FFFF) return false;  // overlong or out of range
    emit(cp);
    i += static_cast<std::size_t>(len);
  }
  return true;
}

class Unpickler {
 public:
  Unpickler(std::span<const std::uint8_t> in, const std::string& source, const PickleLimits& limits)
      : in_(in), source_(source), limits_(limits) {}

  PickleValue run() {
    if (in_.size() > limits_.max_input_bytes)
      throw Error(source_ + ": " + std::to_string(in_.size()) + " bytes exceed the limit of " +
                  std::to_string(limits_.max_input_bytes));
    none_ = make(NodeKind::None);
    true_ = make(NodeKind::Bool);
    true_->boolean = true;
    false_ = make(NodeKind::Bool);
    for (;;) {
      op_pos_ = pos_;
      op_name_ = "opcode";
      if (pos_ >= in_.size()) fail("truncated: expected an opcode (the pickle ends without STOP)");
      const std::uint8_t op = in_[pos_++];
      if (step(op)) break;
    }
    if (!marks_.empty()) fail("a MARK is still open at STOP");
    if (stack_.size() != 1)
      fail("expected exactly one value on the stack at STOP, found " + std::to_string(stack_.size()));
    std::size_t elements = 0, objects = 0;
    return convert(stack_.back(), 0, elements, objects);
  }

 private:
  [[noreturn]] void fail(const std::string& what) const {
    throw Error(source_ + ": byte " + std::to_string(op_pos_) + " (" + op_name_ + "): " + what);
  }

  Node* make(NodeKind kind) {
    if (arena_.size() >= limits_.max_objects)
      fail("more than " + std::to_string(limits_.max_objects) + " objects (PickleLimits::max_objects)");
    Node& n = arena_.emplace_back();
    n.kind = kind;
    n.offset = op_pos_;
    return &n;
  }

  // ---- reading the byte stream -----------------------------------------------------------------
  const std::uint8_t* take(std::uint64_t n, const char* what) {
    const std::size_t left = in_.size() - pos_;
    if (n > left)
      fail("truncated: expected " + std::string(what) + " of " + std::to_string(n) + " bytes, " +
           std::to_string(left) + " left");
    const std::uint8_t* p = in_.data() + pos_;
    pos_ += static_cast<std::size_t>(n);
    return p;
  }
  std::uint64_t read_uint(int bytes, const char* what) {
    const std::uint8_t* p = take(static_cast<std::uint64_t>(bytes), what);
    std::uint64_t v = 0;
    for (int i = bytes - 1; i >= 0; --i) v = (v << 8) | p[i];
    return v;
  }
  std::string read_string(std::uint64_t n, const char* what) {
    const std::uint8_t* p = take(n, what);
    return std::string(reinterpret_cast<const char*>(p), static_cast<std::size_t>(n));
  }
  std::string read_line(const char* what) {
    const std::size_t left = in_.size() - pos_;
    const void* nl = std::memchr(in_.data() + pos_, '\n', left);
    if (!nl) fail(std::string("truncated: expected ") + what + " ending in a newline");
    const std::size_t len = static_cast<std::size_t>(static_cast<const std::uint8_t*>(nl) - (in_.data() + pos_));
    std::string s = read_string(len, what);
    ++pos_;
    return s;
  }

  // ---- the stack ---------------------------------------------------------------------------------
  std::size_t floor() const { return marks_.empty() ? 0 : marks_.back(); }
  void push(Node* n) { stack_.push_back(n); }
  Node* pop(const char* what) {
    if (stack_.size() <= floor()) fail(std::string("stack underflow: expected ") + what);
    Node* n = stack_.back();
    stack_.pop_back();
    return n;
  }
  Node* top(const char* what) {
    if (stack_.size() <= floor()) fail(std::string("stack underflow: expected ") + what);
    return stack_.back();
  }
  std::vector<Node*> pop_mark() {
    if (marks_.empty()) fail("expected a MARK before this opcode");
    const std::size_t m = marks_.back();
    marks_.pop_back();
    std::vector<Node*> items(stack_.begin() + static_cast<std::ptrdiff_t>(m), stack_.end());
    stack_.resize(m);
    return items;
  }
  Node* tuple(std::vector<Node*> items) {
    Node* t = make(NodeKind::Tuple);
    t->items = std::move(items);
    return t;
  }

  // ---- containers ------------------------------------------------------------------------------
  // Python hashes keys; equal keys replace. Scalars get a canonical form (True == 1 == 1.0 as in
  // Python); tuples are keyed by identity, which is enough for data written by a pickler.
  std::optional<std::string> key_of(const Node* k) {
    switch (k->kind) {
      case NodeKind::None: return std::string("n");
      case NodeKind::Bool: return "i" + std::to_string(k->boolean ? 1 : 0);
      case NodeKind::Int: return "i" + std::to_string(k->integer);
      case NodeKind::Float:
        if (k->number == std::trunc(k->number) && std::abs(k->number) < 9.2e18)
          return "i" + std::to_string(static_cast<std::int64_t>(k->number));
        {
          char buf[32];
          std::snprintf(buf, sizeof buf, "f%.17g", k->number);
          return std::string(buf);
        }
      case NodeKind::String: return "s" + k->text;
      case NodeKind::Bytes: return "b" + k->text;
      case NodeKind::Tuple: return "t" + std::to_string(reinterpret_cast<std::uintptr_t>(k));
      default: return std::nullopt;
    }
  }
  void set_item(Node* dict, Node* key, Node* value) {
    if (dict->kind != NodeKind::Dict) fail("expected a dict to set items in, found " + describe(dict));
    const auto k = key_of(key);
    if (!k) fail("unhashable dict key of type " + describe(key));
    auto& index = dict_index_[dict];
    const auto [it, inserted] = index.emplace(*k, dict->items.size());
    if (inserted) {
      dict->items.push_back(key);
      dict->items.push_back(value);
    } else {
      dict->items[it->second + 1] = value;
    }
  }
  void append(Node* list, Node* value) {
    if (list->kind != NodeKind::List) fail("expected a list to append to, found " + describe(list));
    list->items.push_back(value);
  }

  // ---- numpy -------------------------------------------------------------------------------------
  const std::string& expect_text(const Node* n, NodeKind kind, const char* what) {
    if (n->kind != kind) fail(std::string("expected ") + what + " (" + node_kind_name(kind) + "), found " + describe(n));
    return n->text;
  }
  std::vector<std::int64_t> expect_shape(const Node* n) {
    if (n->kind != NodeKind::Tuple) fail("expected the array shape as a tuple, found " + describe(n));
    std::vector<std::int64_t> shape;
    for (const Node* d : n->items) {
      if (d->kind != NodeKind::Int || d->integer < 0) fail("expected non-negative integers in the array shape");
      shape.push_back(d->integer);
    }
    return shape;
  }
  const Node* expect_dtype(const Node* n) {
    if (n->kind != NodeKind::Dtype) fail("expected a numpy.dtype, found " + describe(n));
    if (n->elem.order == '>') fail("big-endian dtype '" + n->elem.name() + "' is not supported");
    return n;
  }
  // prod(shape), refusing any product above the input's byte count: every element needs at least
  // one byte (or one listed value) of the input, so a larger shape is a lie and must not allocate.
  std::uint64_t element_count(const std::vector<std::int64_t>& shape) {
    for (std::int64_t d : shape)
      if (d == 0) return 0;
    std::uint64_t count = 1;
    for (std::int64_t d : shape) {
      const auto ud = static_cast<std::uint64_t>(d);
      if (ud > in_.size() / count) fail("array shape " + shape_text(shape) + " is larger than the input could hold");
      count *= ud;
    }
    return count;
  }
  static std::string shape_text(const std::vector<std::int64_t>& shape) {
    std::string s = "(";
    for (std::size_t i = 0; i < shape.size(); ++i) s += (i ? ", " : "") + std::to_string(shape[i]);
    return s + (shape.size() == 1 ? ",)" : ")");
  }
  // Fills an array node from raw little-endian bytes, reordering Fortran data into C order.
  void fill_array(Node* a, const ElemType& t, std::vector<std::int64_t> shape, bool fortran, const Node* data) {
    const std::uint64_t count = element_count(shape);
    a->elem = t;
    a->shape = std::move(shape);
    if (data->kind == NodeKind::Bytes) {
      const std::uint64_t expected = count * static_cast<std::uint64_t>(t.size);
      if (data->text.size() != expected)
        fail("array " + t.name() + " " + shape_text(a->shape) + " needs " + std::to_string(expected) +
             " bytes of data, found " + std::to_string(data->text.size()));
      a->data.assign(static_cast<std::size_t>(count), 0.0);
      const auto* p = reinterpret_cast<const std::uint8_t*>(data->text.data());
      for (std::size_t i = 0; i < count; ++i) a->data[i] = read_element(p + i * static_cast<std::size_t>(t.size), t);
    } else if (data->kind == NodeKind::List) {
      if (data->items.size() != count)
        fail("array " + shape_text(a->shape) + " needs " + std::to_string(count) + " listed values, found " +
             std::to_string(data->items.size()));
      a->data.assign(static_cast<std::size_t>(count), 0.0);
      for (std::size_t i = 0; i < count; ++i) {
        const Node* v = data->items[i];
        if (v->kind == NodeKind::Float) a->data[i] = v->number;
        else if (v->kind == NodeKind::Int) a->data[i] = static_cast<double>(v->integer);
        else if (v->kind == NodeKind::Bool) a->data[i] = v->boolean ? 1 : 0;
        else fail("expected numbers as the array's listed values, found " + describe(v));
      }
    } else {
      fail("expected the array data as bytes or a list, found " + describe(data));
    }
    if (fortran && a->shape.size() > 1) a->data = fortran_to_c(a->data, a->shape);
    a->built = true;
  }
  static std::vector<double> fortran_to_c(const std::vector<double>& f, const std::vector<std::int64_t>& shape) {
    std::vector<double> c(f.size());
    const std::size_t rank = shape.size();
    std::vector<std::size_t> c_stride(rank, 1);
    for (std::size_t k = rank - 1; k > 0; --k) c_stride[k - 1] = c_stride[k] * static_cast<std::size_t>(shape[k]);
    std::vector<std::int64_t> idx(rank, 0);
    for (std::size_t i = 0; i < f.size(); ++i) {  // i walks Fortran order: axis 0 fastest
      std::size_t ci = 0;
      for (std::size_t k = 0; k < rank; ++k) ci += static_cast<std::size_t>(idx[k]) * c_stride[k];
      c[ci] = f[i];
      for (std::size_t k = 0; k < rank && ++idx[k] == shape[k]; ++k) idx[k] = 0;
    }
    return c;
  }

  Node* reduce(Node* callable, Node* args) {
    if (callable->kind != NodeKind::Global) fail("expected a global to call, found " + describe(callable));
    if (args->kind != NodeKind::Tuple) fail("expected an argument tuple, found " + describe(args));
    const auto& a = args->items;
    auto arity = [&](std::size_t lo, std::size_t hi) {
      if (a.size() < lo || a.size() > hi)
        fail(std::string(callable_name(callable->callable)) + " expects " + std::to_string(lo) +
             (lo == hi ? "" : ".." + std::to_string(hi)) + " arguments, found " + std::to_string(a.size()));
    };
    switch (callable->callable) {
      case Callable::CodecsEncode: {
        arity(2, 2);
        const std::string& text = expect_text(a[0], NodeKind::String, "the text to encode");
        const std::string& codec = expect_text(a[1], NodeKind::String, "the codec name");
        if (codec != "latin1" && codec != "latin-1") fail("_codecs.encode: only latin1 is supported, found '" + codec + "'");
        Node* out = make(NodeKind::Bytes);
        bool in_range = true;
        const bool ok = decode_utf8(text, [&](std::uint32_t cp) {
          if (cp > 0xFF) in_range = false;
          out->text.push_back(static_cast<char>(cp));
        });
        if (!ok) fail("invalid UTF-8 in the text to encode");
        if (!in_range) fail("_codecs.encode: a character beyond U+00FF cannot be latin1");
        return out;
      }
      case Callable::BytesType:
        arity(0, 0);
        return make(NodeKind::Bytes);
      case Callable::DtypeType: {
        arity(1, 3);
        const std::string& name = expect_text(a[0], NodeKind::String, "the dtype name");
        const auto t = parse_elem_type(name);
        if (!t) fail("unsupported dtype '" + name + "' (supported: f4 f8 i1 i2 i4 i8 u1 u2 u4 u8 b1)");
        Node* d = make(NodeKind::Dtype);
        d->elem = *t;
        return d;
      }
      case Callable::Reconstruct: {
        arity(3, 3);
        if (a[0]->kind != NodeKind::Global || a[0]->callable != Callable::NdarrayType)
          fail("_reconstruct: expected numpy.ndarray as the class, found " + describe(a[0]));
        return make(NodeKind::Array);  // BUILD supplies the contents
      }
      case Callable::FromBuffer: {
        arity(4, 4);
        if (a[0]->kind != NodeKind::Bytes) fail("_frombuffer: expected the buffer as bytes, found " + describe(a[0]));
        const Node* dtype = expect_dtype(a[1]);
        auto shape = expect_shape(a[2]);
        const std::string& order = expect_text(a[3], NodeKind::String, "the order");
        if (order != "C" && order != "F") fail("_frombuffer: expected order 'C' or 'F', found '" + order + "'");
        Node* arr = make(NodeKind::Array);
        fill_array(arr, dtype->elem, std::move(shape), order == "F", a[0]);
        return arr;
      }
      case Callable::Scalar: {
        arity(2, 2);
        const Node* dtype = expect_dtype(a[0]);
        const std::string& raw = expect_text(a[1], NodeKind::Bytes, "the scalar's bytes");
        if (raw.size() != static_cast<std::size_t>(dtype->elem.size))
          fail("scalar " + dtype->elem.name() + " needs " + std::to_string(dtype->elem.size) + " bytes, found " +
               std::to_string(raw.size()));
        const double v = read_element(reinterpret_cast<const std::uint8_t*>(raw.data()), dtype->elem);
        if (dtype->elem.kind == 'f') {
          Node* n = make(NodeKind::Float);
          n->number = v;
          return n;
        }
        if (dtype->elem.kind == 'b') return v != 0 ? true_ : false_;
        Node* n = make(NodeKind::Int);
        if (dtype->elem.kind == 'u' && dtype->elem.size == 8) {
          std::uint64_t u;
          std::memcpy(&u, raw.data(), 8);
          if (u > static_cast<std::uint64_t>(std::numeric_limits<std::int64_t>::max()))
            fail("uint64 scalar does not fit in a signed 64-bit integer");
          n->integer = static_cast<std::int64_t>(u);
        } else if (dtype->elem.size == 8) {
          std::memcpy(&n->integer, raw.data(), 8);
        } else {
          n->integer = static_cast<std::int64_t>(v);
        }
        return n;
      }
      case Callable::NdarrayType:
        fail("numpy.ndarray is only accepted as _reconstruct's argument");
    }
    fail("unreachable");
  }

  Node* newobj(Node* cls, Node* args) {
    if (cls->kind != NodeKind::Global) fail("expected a class, found " + describe(cls));
    if (args->kind != NodeKind::Tuple) fail("expected an argument tuple, found " + describe(args));
    // ndarray.__new__ makes an array whose contents BUILD then sets; dtype is created as by a call.
    if (cls->callable == Callable::NdarrayType) return make(NodeKind::Array);
    if (cls->callable == Callable::DtypeType) return reduce(cls, args);
    fail(std::string("NEWOBJ of ") + callable_name(cls->callable) + " is not supported");
  }

  void build(Node* obj, Node* state) {
    if (obj->kind == NodeKind::Dtype) {
      // (version, byteorder, subarray, names, fields, elsize, alignment, flags[, metadata])
      if (state->kind != NodeKind::Tuple || (state->items.size() != 8 && state->items.size() != 9))
        fail("expected a dtype state tuple of 8 or 9 items, found " + describe(state));
      const std::string& order = expect_text(state->items[1], NodeKind::String, "the dtype byte order");
      if (order == ">") obj->elem.order = '>';
      else if (order == "<" || order == "=" || order == "|") obj->elem.order = '<';
      else fail("unknown dtype byte order '" + order + "'");
      for (int i = 2; i <= 4; ++i)
        if (state->items[static_cast<std::size_t>(i)]->kind != NodeKind::None)
          fail("structured or subarray dtypes are not supported");
      obj->built = true;
      return;
    }
    if (obj->kind == NodeKind::Array) {
      if (obj->built) fail("the array already has its contents");
      // (version, shape, dtype, is_fortran, data) or, from old numpy, without the version
      if (state->kind != NodeKind::Tuple || (state->items.size() != 5 && state->items.size() != 4))
        fail("expected an ndarray state tuple of 4 or 5 items, found " + describe(state));
      const std::size_t o = state->items.size() - 4;
      auto shape = expect_shape(state->items[o]);
      const Node* dtype = expect_dtype(state->items[o + 1]);
      const Node* fortran = state->items[o + 2];
      if (fortran->kind != NodeKind::Bool && fortran->kind != NodeKind::Int)
        fail("expected is_fortran as a bool, found " + describe(fortran));
      const bool is_fortran = fortran->kind == NodeKind::Bool ? fortran->boolean : fortran->integer != 0;
      fill_array(obj, dtype->elem, std::move(shape), is_fortran, state->items[o + 3]);
      return;
    }
    fail("BUILD is only supported for numpy arrays and dtypes, found " + describe(obj));
  }

  Node* lookup_global(const std::string& module, const std::string& name) {
    for (const auto& g : kGlobals) {
      if (module == g.module && name == g.name) {
        Node* n = make(NodeKind::Global);
        n->callable = g.callable;
        return n;
      }
    }
    fail("forbidden global '" + module + "." + name + "' (only numpy's array reconstruction is allowed)");
  }

  Node* make_int(std::int64_t v) {
    Node* n = make(NodeKind::Int);
    n->integer = v;
    return n;
  }
  Node* make_text(NodeKind kind, std::string s) {
    if (kind == NodeKind::String && !decode_utf8(s, [](std::uint32_t) {})) fail("invalid UTF-8 in a string");
    Node* n = make(kind);
    n->text = std::move(s);
    return n;
  }
  // Python's long: little-endian two's complement of any length; here it must fit in 64 bits.
  Node* read_long(std::uint64_t n) {
    const std::uint8_t* p = take(n, "the integer's bytes");
    std::uint64_t v = 0;
    const std::size_t low = static_cast<std::size_t>(std::min<std::uint64_t>(n, 8));
    for (std::size_t i = low; i-- > 0;) v = (v << 8) | p[i];
    const bool negative = n > 0 && (p[n - 1] & 0x80);
    if (n < 8 && n > 0 && negative) v |= ~std::uint64_t{0} << (8 * n);
    for (std::uint64_t i = 8; i < n; ++i)
      if (p[i] != (negative ? 0xFF : 0x00)) fail("integer does not fit in 64 bits");
    if (n >= 8 && (static_cast<std::int64_t>(v) < 0) != negative) fail("integer does not fit in 64 bits");
    return make_int(static_cast<std::int64_t>(v));
  }

  void memo_put(std::uint64_t index) {
    Node* n = top("a value to memoise");
    memo_[index] = n;
  }
  Node* memo_get(std::uint64_t index) {
    const auto it = memo_.find(index);
    if (it == memo_.end()) fail("memo entry " + std::to_string(index) + " was never stored");
    return it->second;
  }

  // Executes one opcode; true at STOP.
  bool step(std::uint8_t op) {
    switch (op) {
      case 0x80: {
        op_name_ = "PROTO";
        const auto v = read_uint(1, "the protocol version");
        if (v < 2 || v > 5) fail("unsupported protocol " + std::to_string(v) + " (expected 2..5)");
        return false;
      }
      case 0x95: {
        op_name_ = "FRAME";
        const auto n = read_uint(8, "the frame length");
        if (n > in_.size() - pos_)
          fail("truncated: the frame declares " + std::to_string(n) + " bytes, " + std::to_string(in_.size() - pos_) +
               " left");
        return false;  // frames only group reads; the bytes are parsed as they come
      }
      case '.': op_name_ = "STOP"; return true;
      case '(': op_name_ = "MARK"; marks_.push_back(stack_.size()); return false;
      case '0': op_name_ = "POP"; pop("a value to pop"); return false;
      case '1': op_name_ = "POP_MARK"; pop_mark(); return false;
      case 'N': op_name_ = "NONE"; push(none_); return false;
      case 0x88: op_name_ = "NEWTRUE"; push(true_); return false;
      case 0x89: op_name_ = "NEWFALSE"; push(false_); return false;
      case 'J': {
        op_name_ = "BININT";
        push(make_int(static_cast<std::int32_t>(static_cast<std::uint32_t>(read_uint(4, "a 4-byte integer")))));
        return false;
      }
      case 'K': op_name_ = "BININT1"; push(make_int(static_cast<std::int64_t>(read_uint(1, "a 1-byte integer")))); return false;
      case 'M': op_name_ = "BININT2"; push(make_int(static_cast<std::int64_t>(read_uint(2, "a 2-byte integer")))); return false;
      case 0x8a: op_name_ = "LONG1"; push(read_long(read_uint(1, "the integer's length"))); return false;
      case 0x8b: {
        op_name_ = "LONG4";
        const auto n = static_cast<std::int32_t>(static_cast<std::uint32_t>(read_uint(4, "the integer's length")));
        if (n < 0) fail("negative integer length");
        push(read_long(static_cast<std::uint64_t>(n)));
        return false;
      }
      case 'G': {
        op_name_ = "BINFLOAT";
        const std::uint8_t* p = take(8, "a big-endian double");
        std::uint64_t bits = 0;
        for (int i = 0; i < 8; ++i) bits = (bits << 8) | p[i];
        Node* n = make(NodeKind::Float);
        n->number = std::bit_cast<double>(bits);
        push(n);
        return false;
      }
      case 0x8c: op_name_ = "SHORT_BINUNICODE"; push(make_text(NodeKind::String, read_string(read_uint(1, "the string length"), "the string"))); return false;
      case 'X': op_name_ = "BINUNICODE"; push(make_text(NodeKind::String, read_string(read_uint(4, "the string length"), "the string"))); return false;
      case 0x8d: op_name_ = "BINUNICODE8"; push(make_text(NodeKind::String, read_string(read_uint(8, "the string length"), "the string"))); return false;
      case 'C': op_name_ = "SHORT_BINBYTES"; push(make_text(NodeKind::Bytes, read_string(read_uint(1, "the bytes length"), "the bytes"))); return false;
      case 'B': op_name_ = "BINBYTES"; push(make_text(NodeKind::Bytes, read_string(read_uint(4, "the bytes length"), "the bytes"))); return false;
      case 0x8e: op_name_ = "BINBYTES8"; push(make_text(NodeKind::Bytes, read_string(read_uint(8, "the bytes length"), "the bytes"))); return false;
      case 0x96: op_name_ = "BYTEARRAY8"; push(make_text(NodeKind::Bytes, read_string(read_uint(8, "the bytearray length"), "the bytearray"))); return false;
      case '}': op_name_ = "EMPTY_DICT"; push(make(NodeKind::Dict)); return false;
      case ']': op_name_ = "EMPTY_LIST"; push(make(NodeKind::List)); return false;
      case ')': op_name_ = "EMPTY_TUPLE"; push(tuple({})); return false;
      case 't': op_name_ = "TUPLE"; push(tuple(pop_mark())); return false;
      case 0x85: case 0x86: case 0x87: {
        const int n = op - 0x84;
        op_name_ = n == 1 ? "TUPLE1" : n == 2 ? "TUPLE2" : "TUPLE3";
        std::vector<Node*> items(static_cast<std::size_t>(n));
        for (int i = n - 1; i >= 0; --i) items[static_cast<std::size_t>(i)] = pop("a tuple item");
        push(tuple(std::move(items)));
        return false;
      }
      case 's': {
        op_name_ = "SETITEM";
        Node* value = pop("a dict value");
        Node* key = pop("a dict key");
        set_item(top("a dict"), key, value);
        return false;
      }
      case 'u': {
        op_name_ = "SETITEMS";
        auto items = pop_mark();
        if (items.size() % 2) fail("expected key/value pairs, found an odd number of items");
        Node* dict = top("a dict");
        for (std::size_t i = 0; i < items.size(); i += 2) set_item(dict, items[i], items[i + 1]);
        return false;
      }
      case 'a': {
        op_name_ = "APPEND";
        Node* value = pop("a list item");
        append(top("a list"), value);
        return false;
      }
      case 'e': {
        op_name_ = "APPENDS";
        auto items = pop_mark();
        Node* list = top("a list");
        for (Node* v : items) append(list, v);
        return false;
      }
      case 0x94: op_name_ = "MEMOIZE"; memo_put(memo_.size()); return false;
      case 'q': op_name_ = "BINPUT"; memo_put(read_uint(1, "the memo index")); return false;
      case 'r': op_name_ = "LONG_BINPUT"; memo_put(read_uint(4, "the memo index")); return false;
      case 'h': op_name_ = "BINGET"; push(memo_get(read_uint(1, "the memo index"))); return false;
      case 'j': op_name_ = "LONG_BINGET"; push(memo_get(read_uint(4, "the memo index"))); return false;
      case 'c': {
        op_name_ = "GLOBAL";
        const std::string module = read_line("the module name");
        const std::string name = read_line("the global's name");
        push(lookup_global(module, name));
        return false;
      }
      case 0x93: {
        op_name_ = "STACK_GLOBAL";
        Node* name = pop("the global's name");
        Node* module = pop("the module name");
        // the top of the stack is checked first (sequenced: the order of a call's arguments is not)
        const auto& global = expect_text(name, NodeKind::String, "the global's name");
        const auto& from = expect_text(module, NodeKind::String, "the module name");
        push(lookup_global(from, global));
        return false;
      }
      case 'R': {
        op_name_ = "REDUCE";
        Node* args = pop("an argument tuple");
        Node* callable = pop("a callable");
        push(reduce(callable, args));
        return false;
      }
      case 0x81: {
        op_name_ = "NEWOBJ";
        Node* args = pop("an argument tuple");
        Node* cls = pop("a class");
        push(newobj(cls, args));
        return false;
      }
      case 'b': {
        op_name_ = "BUILD";
        Node* state = pop("the state");
        build(top("an object to build"), state);
        return false;
      }
      default: break;
    }
    static const std::unordered_map<int, const char*> kUnsupported = {
        {'I', "INT"}, {'L', "LONG"}, {'F', "FLOAT"}, {'S', "STRING"}, {'V', "UNICODE"}, {'T', "BINSTRING"},
        {'U', "SHORT_BINSTRING"}, {'p', "PUT"}, {'g', "GET"}, {'d', "DICT"}, {'l', "LIST"}, {'i', "INST"},
        {'o', "OBJ"}, {'P', "PERSID"}, {'Q', "BINPERSID"}, {'2', "DUP"}, {0x82, "EXT1"}, {0x83, "EXT2"},
        {0x84, "EXT4"}, {0x8f, "EMPTY_SET"}, {0x90, "ADDITEMS"}, {0x91, "FROZENSET"}, {0x92, "NEWOBJ_EX"},
        {0x97, "NEXT_BUFFER"}, {0x98, "READONLY_BUFFER"}};
    const auto it = kUnsupported.find(op);
    char hex[8];
    std::snprintf(hex, sizeof hex, "0x%02x", op);
    if (it != kUnsupported.end()) {
      op_name_ = it->second;
      fail(std::string("opcode ") + hex + " is not supported (protocol 0/1 text opcodes, sets, extensions and "
           "out-of-band buffers are not accepted)");
    }
    fail(std::string("unknown opcode ") + hex);
  }

  // ---- the result ------------------------------------------------------------------------------
  PickleValue convert(const Node* n, int depth, std::size_t& elements, std::size_t& objects) {
    op_pos_ = n->offset;
    op_name_ = "result";
    if (depth > limits_.max_depth)
      fail("nested deeper than " + std::to_string(limits_.max_depth) + " (PickleLimits::max_depth)");
    if (++objects > limits_.max_objects)
      fail("the result holds more than " + std::to_string(limits_.max_objects) +
           " values (shared references expand; PickleLimits::max_objects)");
    PickleValue v;
    using K = PickleValue::Kind;
    switch (n->kind) {
      case NodeKind::None: v.kind = K::None; break;
      case NodeKind::Bool: v.kind = K::Bool, v.boolean = n->boolean; break;
      case NodeKind::Int: v.kind = K::Int, v.integer = n->integer; break;
      case NodeKind::Float: v.kind = K::Float, v.number = n->number; break;
      case NodeKind::String: v.kind = K::String, v.text = n->text; break;
      case NodeKind::Bytes: v.kind = K::Bytes, v.text = n->text; break;
      case NodeKind::List:
      case NodeKind::Tuple:
        v.kind = n->kind == NodeKind::List ? K::List : K::Tuple;
        v.items.reserve(n->items.size());
        for (const Node* c : n->items) v.items.push_back(convert(c, depth + 1, elements, objects));
        break;
      case NodeKind::Dict:
        v.kind = K::Dict;
        v.entries.reserve(n->items.size() / 2);
        for (std::size_t i = 0; i < n->items.size(); i += 2) {
          PickleValue key = convert(n->items[i], depth + 1, elements, objects);
          v.entries.emplace_back(std::move(key), convert(n->items[i + 1], depth + 1, elements, objects));
        }
        break;
      case NodeKind::Array:
        if (!n->built) fail("a numpy array never received its contents (BUILD)");
        elements += n->data.size();
        if (elements > in_.size() + limits_.array_element_slack)
          fail("the result's arrays hold more elements than the input has bytes (shared references expand)");
        v.kind = K::NdArray;
        v.array.dtype = n->elem.name();
        v.array.shape = n->shape;
        v.array.data = n->data;
        break;
      case NodeKind::Dtype:
      case NodeKind::Global:
        fail("the result holds a " + describe(n) + ", which has no value form");
    }
    return v;
  }

  std::span<const std::uint8_t> in_;
  const std::string& source_;
  const PickleLimits& limits_;
  std::size_t pos_ = 0;
  std::size_t op_pos_ = 0;
  const char* op_name_ = "opcode";
  std::deque<Node> arena_;  // stable addresses; frees everything, cycles included, at once
  std::vector<Node*> stack_;
  std::vector<std::size_t> marks_;
  std::unordered_map<std::uint64_t, Node*> memo_;
  std::unordered_map<const Node*, std::unordered_map<std::string, std::size_t>> dict_index_;
  Node* none_ = nullptr;
  Node* true_ = nullptr;
  Node* false_ = nullptr;
};

}  // namespace

std::string_view kind_name(PickleValue::Kind kind) {
  using K = PickleValue::Kind;
  switch (kind) {
    case K::None: return "None";
    case K::Bool: return "bool";
    case K::Int: return "int";
    case K::Float: return "float";
    case K::String: return "str";
    case K::Bytes: return "bytes";
    case K::List: return "list";
    case K::Tuple: return "tuple";
    case K::Dict: return "dict";
    case K::NdArray: return "numpy.ndarray";
  }
  return "?";
}

const PickleValue* PickleValue::find(std::string_view key) const {
  if (kind != Kind::Dict) return nullptr;
  for (const auto& [k, v] : entries)
    if (k.kind == Kind::String && k.text == key) return &v;
  return nullptr;
}

double PickleValue::to_double() const {
  switch (kind) {
    case Kind::Bool: return boolean ? 1.0 : 0.0;
    case Kind::Int: return static_cast<double>(integer);
    case Kind::Float: return number;
    default: return 0.0;
  }
}

PickleValue parse_pickle(std::span<const std::uint8_t> bytes, const std::string& source, const PickleLimits& limits) {
  return Unpickler(bytes, source, limits).run();
}

PickleValue load_pickle(const std::string& path, const PickleLimits& limits) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(path + ": cannot open");
  in.seekg(0, std::ios::end);
  const std::streamoff size = in.tellg();
  if (size < 0) throw Error(path + ": cannot read");
  if (static_cast<std::uint64_t>(size) > limits.max_input_bytes)
    throw Error(path + ": " + std::to_string(size) + " bytes exceed the limit of " + std::to_string(limits.max_input_bytes));
  in.seekg(0);
  std::vector<std::uint8_t> bytes(static_cast<std::size_t>(size));
  if (!in.read(reinterpret_cast<char*>(bytes.data()), size)) throw Error(path + ": cannot read");
  return parse_pickle(bytes, path, limits);
}

}  // namespace relnwm::robot
