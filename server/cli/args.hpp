// A small command-line parser for the relnwm subcommands: declared options, --help text from the
// declarations, and UsageError (exit code 2) for anything it does not understand.
#pragma once

#include <map>
#include <optional>
#include <span>
#include <stdexcept>
#include <string>
#include <vector>

namespace relnwm::cli {

/// A usage error: the command line is wrong (exit 2), as opposed to relnwm::Error (exit 1).
class UsageError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

class ParsedArgs {
 public:
  bool has(const std::string& name) const { return values_.count(name) > 0; }
  /// The option's value, or its default; throws UsageError when required and absent.
  std::string get(const std::string& name) const;
  std::optional<std::string> maybe(const std::string& name) const;
  long long get_int(const std::string& name, long long min, long long max) const;
  double get_double(const std::string& name) const;
  const std::vector<std::string>& positionals() const { return positionals_; }
  bool help() const { return help_; }

 private:
  friend class ArgParser;
  std::map<std::string, std::string> values_;
  std::vector<std::string> positionals_;
  bool help_ = false;
};

class ArgParser {
 public:
  /// `usage` is the synopsis after "relnwm", e.g. "encode IMAGE... --weights W".
  ArgParser(std::string usage, std::string summary) : usage_(std::move(usage)), summary_(std::move(summary)) {}

  ArgParser& option(const std::string& name, const std::string& metavar, const std::string& help,
                    std::optional<std::string> default_value = {});
  ArgParser& flag(const std::string& name, const std::string& help);
  /// Positional arguments: min..max of them (max < 0: unbounded).
  ArgParser& positionals(const std::string& metavar, const std::string& help, int min, int max);
  /// Extra text printed after the options.
  ArgParser& epilog(std::string text);

  ParsedArgs parse(std::span<const std::string> args) const;
  std::string help_text() const;

 private:
  struct Spec {
    std::string name, metavar, help;
    std::optional<std::string> default_value;
    bool is_flag = false;
  };
  std::string usage_, summary_, epilog_;
  std::vector<Spec> specs_;
  std::string pos_metavar_, pos_help_;
  int pos_min_ = 0, pos_max_ = 0;
};

}  // namespace relnwm::cli
