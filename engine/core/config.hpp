// JSON configuration for every component: one struct per component with `{}` defaults and one
// `visit` function that lists its fields once; that list drives loading (unknown keys rejected,
// errors naming the key path), saving and the field documentation printed by --help.
//
//   struct PlannerConfig {
//     int samples = 120;
//     template <class V> void visit(V& v) { v("samples", samples, "candidates per iteration"); }
//     void validate() const;  // optional: throws relnwm::Error("samples: must be >= 1")
//   };
//   auto cfg = config::from_json<PlannerConfig>(j, "planner");  // "planner.samples: expected integer"
//
// Enums are strings; an enum type E provides `enum_table(E)` returning {value, name} pairs (ADL).
#pragma once

#include <cmath>
#include <cstdint>
#include <limits>
#include <nlohmann/json.hpp>
#include <set>
#include <optional>
#include <string>
#include <string_view>
#include <type_traits>
#include <vector>

#include "engine/core/error.hpp"

namespace relnwm::config {

using Json = nlohmann::json;

template <class T>
concept Enum = std::is_enum_v<T> && requires(T t) { enum_table(t); };

template <class E>
  requires Enum<E>
std::string_view enum_name(E value) {
  for (const auto& [v, name] : enum_table(value))
    if (v == value) return name;
  return "?";
}

/// The value named `name`, or none.
template <class E>
  requires Enum<E>
std::optional<E> enum_value(std::string_view name) {
  for (const auto& [v, n] : enum_table(E{}))
    if (n == name) return v;
  return std::nullopt;
}

template <class E>
  requires Enum<E>
std::string enum_choices() {
  std::string s;
  for (const auto& [v, name] : enum_table(E{})) s += (s.empty() ? "" : " | ") + std::string(name);
  return s;
}

inline std::string join_path(const std::string& path, std::string_view key) {
  return path.empty() ? std::string(key) : path + "." + std::string(key);
}

inline const char* json_type_name(const Json& j) {
  if (j.is_null()) return "null";
  if (j.is_boolean()) return "boolean";
  if (j.is_number_integer()) return "integer";
  if (j.is_number()) return "number";
  if (j.is_string()) return "string";
  if (j.is_array()) return "array";
  return "object";
}

template <class T>
T from_json(const Json& j, const std::string& path);

/// Reads one value of type T from j; `path` names it in errors.
template <class T>
void read_value(const Json& j, const std::string& path, T& out) {
  auto fail = [&](const std::string& expected) {
    throw Error(path + ": expected " + expected + ", got " + json_type_name(j));
  };
  if constexpr (std::is_same_v<T, bool>) {
    if (!j.is_boolean()) fail("boolean");
    out = j.get<bool>();
  } else if constexpr (std::is_integral_v<T>) {
    if (!j.is_number_integer()) fail("integer");
    if constexpr (std::is_unsigned_v<T>) {
      if (j.is_number_unsigned() ? j.get<std::uint64_t>() > std::numeric_limits<T>::max()
                                 : j.get<std::int64_t>() < 0)
        throw Error(path + ": " + j.dump() + " is out of range");
      out = static_cast<T>(j.get<std::uint64_t>());
    } else {
      if (j.is_number_unsigned() && j.get<std::uint64_t>() > static_cast<std::uint64_t>(std::numeric_limits<T>::max()))
        throw Error(path + ": " + j.dump() + " is out of range");
      const auto v = j.get<std::int64_t>();
      if (v < std::numeric_limits<T>::min() || v > std::numeric_limits<T>::max())
        throw Error(path + ": " + j.dump() + " is out of range");
      out = static_cast<T>(v);
    }
  } else if constexpr (std::is_floating_point_v<T>) {
    if (!j.is_number()) fail("number");
    out = j.get<T>();
    if (!std::isfinite(out)) throw Error(path + ": must be finite");
  } else if constexpr (std::is_same_v<T, std::string>) {
    if (!j.is_string()) fail("string");
    out = j.get<std::string>();
  } else if constexpr (Enum<T>) {
    if (!j.is_string()) fail("string (" + enum_choices<T>() + ")");
    const auto name = j.get<std::string>();
    for (const auto& [v, n] : enum_table(T{}))
      if (n == name) {
        out = v;
        return;
      }
    throw Error(path + ": unknown value '" + name + "' (expected " + enum_choices<T>() + ")");
  } else if constexpr (requires { typename T::value_type; out.push_back(std::declval<typename T::value_type>()); }) {
    if (!j.is_array()) fail("array");
    out.clear();
    for (std::size_t i = 0; i < j.size(); ++i) {
      typename T::value_type v{};
      read_value(j[i], path + "[" + std::to_string(i) + "]", v);
      out.push_back(std::move(v));
    }
  } else {
    out = from_json<T>(j, path);
  }
}

template <class T>
Json write_value(const T& v);

/// The visitor that loads a struct's fields from a JSON object.
class JsonReader {
 public:
  JsonReader(const Json& j, std::string path) : j_(j), path_(std::move(path)) {}

  template <class T>
  void operator()(std::string_view key, T& value, std::string_view /*doc*/ = {}) {
    const std::string k(key);
    seen_.insert(k);
    const auto it = j_.find(k);
    if (it == j_.end()) return;  // keep the default
    read_value(*it, join_path(path_, key), value);
  }

  void reject_unknown() const {
    for (const auto& [k, v] : j_.items())
      if (!seen_.count(k)) {
        std::string known;
        for (const auto& s : seen_) known += (known.empty() ? "" : ", ") + s;
        throw Error(join_path(path_, k) + ": unknown key (known keys: " + known + ")");
      }
  }

 private:
  const Json& j_;
  std::string path_;
  std::set<std::string> seen_;
};

/// The visitor that saves a struct's fields to a JSON object.
class JsonWriter {
 public:
  template <class T>
  void operator()(std::string_view key, const T& value, std::string_view /*doc*/ = {}) {
    j_[std::string(key)] = write_value(value);
  }
  Json take() { return std::move(j_); }

 private:
  Json j_ = Json::object();
};

/// The visitor that lists fields with their defaults and documentation (for --help).
class FieldLister {
 public:
  explicit FieldLister(std::string prefix) : prefix_(std::move(prefix)) {}
  template <class T>
  void operator()(std::string_view key, const T& value, std::string_view doc = {}) {
    const std::string path = join_path(prefix_, key);
    if constexpr (std::is_class_v<T> && !std::is_same_v<T, std::string> &&
                  !requires { typename T::value_type; }) {
      FieldLister inner(path);
      const_cast<T&>(value).visit(inner);
      out_ += inner.out_;
    } else {
      out_ += "  " + path + " = " + write_value(value).dump();
      if (!doc.empty()) out_ += "  (" + std::string(doc) + ")";
      out_ += "\n";
    }
  }
  const std::string& text() const { return out_; }

 private:
  std::string prefix_;
  std::string out_;
};

template <class T>
Json write_value(const T& v) {
  if constexpr (Enum<T>) {
    return std::string(enum_name(v));
  } else if constexpr (std::is_arithmetic_v<T> || std::is_same_v<T, std::string>) {
    return v;
  } else if constexpr (requires { typename T::value_type; v.begin(); }) {
    Json a = Json::array();
    for (const auto& e : v) a.push_back(write_value(e));
    return a;
  } else {
    JsonWriter w;
    const_cast<T&>(v).visit(w);
    return w.take();
  }
}

/// Loads T from a JSON object: absent keys keep their defaults, unknown keys and wrong types are
/// errors naming the key path, and T::validate() (when present) runs last.
template <class T>
T from_json(const Json& j, const std::string& path) {
  if (!j.is_object()) throw Error((path.empty() ? std::string("config") : path) + ": expected object, got " + json_type_name(j));
  T t{};
  JsonReader r(j, path);
  t.visit(r);
  r.reject_unknown();
  if constexpr (requires { t.validate(); }) {
    try {
      t.validate();
    } catch (const Error& e) {
      throw path.empty() ? e : e.with_context(path);
    }
  }
  return t;
}

template <class T>
Json to_json(const T& t) {
  return write_value(t);
}

/// The documentation of T's fields with their defaults, one per line.
template <class T>
std::string describe(const std::string& prefix) {
  T t{};
  FieldLister l(prefix);
  t.visit(l);
  return l.text();
}

/// Parses JSON text; a syntax error names `source` and the byte offset.
Json parse(std::string_view text, const std::string& source);
/// Reads and parses a JSON file.
Json load_file(const std::string& path);

}  // namespace relnwm::config
