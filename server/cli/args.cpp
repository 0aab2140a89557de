#include "server/cli/args.hpp"

#include <charconv>
#include <cstdlib>

namespace relnwm::cli {

std::string ParsedArgs::get(const std::string& name) const {
  auto it = values_.find(name);
  if (it == values_.end()) throw UsageError("missing required option --" + name);
  return it->second;
}

std::optional<std::string> ParsedArgs::maybe(const std::string& name) const {
  auto it = values_.find(name);
  if (it == values_.end()) return std::nullopt;
  return it->second;
}

long long ParsedArgs::get_int(const std::string& name, long long min, long long max) const {
  const std::string s = get(name);
  long long v = 0;
  const auto [end, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  if (ec != std::errc() || end != s.data() + s.size())
    throw UsageError("--" + name + ": expected an integer, got '" + s + "'");
  if (v < min || v > max)
    throw UsageError("--" + name + ": " + s + " is outside [" + std::to_string(min) + ", " + std::to_string(max) + "]");
  return v;
}

double ParsedArgs::get_double(const std::string& name) const {
  const std::string s = get(name);
  char* end = nullptr;
  const double v = std::strtod(s.c_str(), &end);
  if (s.empty() || *end != '\0') throw UsageError("--" + name + ": expected a number, got '" + s + "'");
  return v;
}

ArgParser& ArgParser::option(const std::string& name, const std::string& metavar, const std::string& help,
                             std::optional<std::string> default_value) {
  specs_.push_back({name, metavar, help, std::move(default_value), false});
  return *this;
}

ArgParser& ArgParser::flag(const std::string& name, const std::string& help) {
  specs_.push_back({name, "", help, std::nullopt, true});
  return *this;
}

ArgParser& ArgParser::positionals(const std::string& metavar, const std::string& help, int min, int max) {
  pos_metavar_ = metavar;
  pos_help_ = help;
  pos_min_ = min;
  pos_max_ = max;
  return *this;
}

ArgParser& ArgParser::epilog(std::string text) {
  epilog_ = std::move(text);
  return *this;
}

ParsedArgs ArgParser::parse(std::span<const std::string> args) const {
  ParsedArgs out;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    if (a == "--help" || a == "-h") {
      out.help_ = true;
      return out;
    }
    if (a.size() > 2 && a.rfind("--", 0) == 0) {
      std::string name = a.substr(2), value;
      bool inline_value = false;
      if (auto eq = name.find('='); eq != std::string::npos) {
        value = name.substr(eq + 1);
        name = name.substr(0, eq);
        inline_value = true;
      }
      const Spec* spec = nullptr;
      for (const auto& s : specs_)
        if (s.name == name) spec = &s;
      if (!spec) throw UsageError("unknown option --" + name);
      if (spec->is_flag) {
        if (inline_value) throw UsageError("--" + name + " takes no value");
        out.values_[name] = "1";
        continue;
      }
      if (!inline_value) {
        if (i + 1 >= args.size()) throw UsageError("--" + name + " needs a value (" + spec->metavar + ")");
        value = args[++i];
      }
      out.values_[name] = value;
      continue;
    }
    out.positionals_.push_back(a);
  }
  for (const auto& s : specs_)
    if (!out.values_.count(s.name) && s.default_value) out.values_[s.name] = *s.default_value;
  const int n = static_cast<int>(out.positionals_.size());
  if (n < pos_min_) throw UsageError("expected " + (pos_metavar_.empty() ? std::string("arguments") : pos_metavar_));
  if (pos_max_ >= 0 && n > pos_max_)
    throw UsageError(pos_max_ == 0 ? "unexpected argument '" + out.positionals_[0] + "'"
                                   : "too many arguments (at most " + std::to_string(pos_max_) + ")");
  return out;
}

std::string ArgParser::help_text() const {
  std::string s = "usage: relnwm " + usage_ + "\n\n" + summary_ + "\n";
  if (!pos_metavar_.empty()) s += "\n  " + pos_metavar_ + "\n      " + pos_help_ + "\n";
  if (!specs_.empty()) s += "\noptions:\n";
  for (const auto& o : specs_) {
    std::string left = "  --" + o.name + (o.is_flag ? "" : " " + o.metavar);
    s += left + "\n      " + o.help;
    if (o.default_value) s += " (default: " + *o.default_value + ")";
    s += "\n";
  }
  s += "  --help\n      show this help\n";
  if (!epilog_.empty()) s += "\n" + epilog_ + "\n";
  return s;
}

}  // namespace relnwm::cli
