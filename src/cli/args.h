// A small command-line parser in oiiotool's habits: long options with values,
// flags, positional arguments, per-subcommand help with an example.
#pragma once
#include <map>
#include <string>
#include <vector>

namespace bokeh {

struct OptSpec {
  std::string name;   // "--focal-length" (and optional short "-o" in alias)
  std::string alias;  // "-o" or ""
  std::string value;  // "MM" (empty = flag)
  std::string help;
};

class Args {
 public:
  Args(std::string command, std::string usage, std::vector<OptSpec> specs, std::string example);
  // Parses argv[first..]; throws bokeh::Error on an unknown option or a missing value.
  void parse(int argc, char** argv, int first);
  bool has(const std::string& name) const;
  std::string get(const std::string& name, const std::string& def = "") const;
  double number(const std::string& name, double def) const;  // throws naming the option
  int integer(const std::string& name, int def) const;
  const std::vector<std::string>& positional() const { return pos_; }
  std::string help() const;
  bool help_requested() const { return help_; }
  // A subcommand's start: parses argv[first..]; with --help prints the help
  // and returns false (the command then exits 0); else sets the log level
  // from -q / -v and returns true.
  bool start(int argc, char** argv, int first);

 private:
  std::string cmd_, usage_, example_;
  std::vector<OptSpec> specs_;
  std::map<std::string, std::string> vals_;
  std::vector<std::string> pos_;
  bool help_ = false;
};

}  // namespace bokeh
