#include "pipeline/sequence.h"

#include <cctype>
#include <cstdio>
#include <cstdlib>
#include <set>
#include <sstream>

#include "core/error.h"

namespace bokeh::pipeline {

std::string FramePattern::format(int frame) const {
  if (!is_sequence) return text;
  char buf[32];
  if (frame < 0) std::snprintf(buf, sizeof buf, "-%0*d", padding, -frame);
  else std::snprintf(buf, sizeof buf, "%0*d", padding, frame);
  return prefix + buf + suffix;
}

FramePattern parse_pattern(const std::string& s) {
  FramePattern p;
  p.text = s;
  // only the file name part may hold the field (directories named "#1" stay literal)
  size_t base = s.find_last_of('/');
  base = base == std::string::npos ? 0 : base + 1;
  int found = 0;
  for (size_t i = base; i < s.size();) {
    char c = s[i];
    if (c == '#' || c == '@') {
      size_t j = i;
      while (j < s.size() && s[j] == c) ++j;
      if (found++) throw UsageError(s + ": more than one frame-number field");
      p.prefix = s.substr(0, i);
      p.padding = (int)(j - i);
      p.suffix = s.substr(j);
      i = j;
    } else if (c == '%') {
      size_t j = i + 1;
      bool zero = j < s.size() && s[j] == '0';
      if (zero) ++j;
      size_t d0 = j;
      while (j < s.size() && std::isdigit((unsigned char)s[j])) ++j;
      if (j >= s.size() || s[j] != 'd') throw UsageError(s + ": '%' must be a frame field like %04d or %d");
      if (found++) throw UsageError(s + ": more than one frame-number field");
      int width = j > d0 ? std::atoi(s.substr(d0, j - d0).c_str()) : 0;
      if (width > 0 && !zero) throw UsageError(s + ": %" + s.substr(d0, j - d0) + "d: use %0" + s.substr(d0, j - d0) + "d (zero padded)");
      p.prefix = s.substr(0, i);
      p.padding = width;
      p.suffix = s.substr(j + 1);
      i = j + 1;
    } else {
      ++i;
    }
  }
  p.is_sequence = found == 1;
  if (p.padding > 12) throw UsageError(s + ": frame padding of " + std::to_string(p.padding) + " digits is too wide");
  return p;
}

namespace {
long parse_int(const std::string& item, const std::string& t) {
  if (t.empty()) throw UsageError("--frames: \"" + item + "\": missing number");
  char* end = nullptr;
  long v = std::strtol(t.c_str(), &end, 10);
  if (*end != '\0' || end == t.c_str()) throw UsageError("--frames: \"" + item + "\": \"" + t + "\" is not an integer");
  if (v < -100000000 || v > 100000000) throw UsageError("--frames: \"" + item + "\": frame number out of range");
  return v;
}
}  // namespace

std::vector<int> parse_frames(const std::string& s) {
  std::vector<int> out;
  std::set<int> seen;
  std::stringstream ss(s);
  std::string item;
  bool any = false;
  while (std::getline(ss, item, ',')) {
    std::string t;
    for (char c : item)
      if (!std::isspace((unsigned char)c)) t += c;
    if (t.empty()) throw UsageError("--frames \"" + s + "\": empty item");
    any = true;
    long step = 1;
    size_t x = t.find_first_of("xX");
    std::string range = t;
    if (x != std::string::npos) {
      step = parse_int(item, t.substr(x + 1));
      if (step < 1) throw UsageError("--frames: \"" + item + "\": the step must be >= 1");
      range = t.substr(0, x);
    }
    // a range "a-b"; a leading '-' is a negative frame number
    size_t dash = range.find('-', 1);
    long a, b;
    if (dash == std::string::npos) {
      if (x != std::string::npos) throw UsageError("--frames: \"" + item + "\": a step needs a range (a-bxN)");
      a = b = parse_int(item, range);
    } else {
      a = parse_int(item, range.substr(0, dash));
      b = parse_int(item, range.substr(dash + 1));
      if (b < a) throw UsageError("--frames: \"" + item + "\": the range ends before it starts");
    }
    if ((b - a) / step > 1000000) throw UsageError("--frames: \"" + item + "\": more than a million frames");
    for (long f = a; f <= b; f += step)
      if (seen.insert((int)f).second) out.push_back((int)f);
  }
  if (!any) throw UsageError("--frames: empty frame list");
  return out;
}

std::string frames_to_string(const std::vector<int>& frames) {
  std::string o;
  for (size_t i = 0; i < frames.size();) {
    size_t j = i;
    while (j + 1 < frames.size() && frames[j + 1] == frames[j] + 1) ++j;
    if (!o.empty()) o += ",";
    o += std::to_string(frames[i]);
    if (j > i) o += "-" + std::to_string(frames[j]);
    i = j + 1;
  }
  return o;
}

const char* status_name(FrameStatus s) {
  switch (s) {
    case FrameStatus::Done: return "done";
    case FrameStatus::Skipped: return "skipped";
    case FrameStatus::Failed: return "failed";
    case FrameStatus::Missing: return "missing";
  }
  return "?";
}

int Summary::count(FrameStatus s) const {
  int n = 0;
  for (auto& f : frames) n += f.status == s;
  return n;
}

std::string Summary::line() const {
  std::ostringstream o;
  o << frames.size() << " frame" << (frames.size() == 1 ? "" : "s") << ":";
  bool first = true;
  for (FrameStatus s : {FrameStatus::Done, FrameStatus::Skipped, FrameStatus::Failed, FrameStatus::Missing}) {
    std::vector<int> which;
    for (auto& f : frames)
      if (f.status == s) which.push_back(f.frame);
    o << (first ? " " : ", ") << which.size() << " " << status_name(s);
    first = false;
    if (!which.empty() && (s == FrameStatus::Failed || s == FrameStatus::Missing))
      o << " (" << frames_to_string(which) << ")";
  }
  return o.str();
}

}  // namespace bokeh::pipeline
