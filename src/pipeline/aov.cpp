#include "pipeline/aov.h"

#include <algorithm>
#include <cctype>
#include <map>
#include <sstream>

#include "core/error.h"

namespace bokeh::pipeline {

std::string layer_of(const std::string& channel) {
  size_t d = channel.find_last_of('.');
  return d == std::string::npos ? "" : channel.substr(0, d);
}

std::vector<std::string> split_list(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ','))
    if (!item.empty()) out.push_back(item);
  return out;
}

namespace {

std::string lower(std::string s) {
  for (auto& c : s) c = (char)std::tolower((unsigned char)c);
  return s;
}

// Whole words (split on . _ - space and digits) that mark data.
const char* kDataWords[] = {"z", "n", "p", "ng", "nn", "uv", "st", "id", "ids", "ao", "pref", "pw", "pz",
                            "mask", "matte", "coverage", "shadow", "raw", "col", "alpha"};
// Substrings that mark data (checked before the colour ones: never blur data).
const char* kDataParts[] = {"depth", "normal", "position", "vector", "motion", "velocity", "crypto", "object",
                            "material", "index", "albedo", "diffcol", "glosscol", "transcol", "occlusion",
                            "multimatte", "puzzle", "wire", "fresnel", "facing", "distance", "samplerate",
                            "variance", "denoise", "filter", "rawlight", "rawgi", "rawrefl", "rawrefr",
                            "rawtotal", "rawshadow"};
// Whole words that mark colour.
const char* kColourWords[] = {"gi", "rgb", "spec", "diff", "refl", "refr", "sss"};
// Substrings that mark colour (additive light).
const char* kColourParts[] = {"beauty", "combined", "rgba", "diffuse", "diff", "specular", "spec", "emission",
                              "emit", "glossy", "gloss", "transmission", "trans", "volume", "indirect", "direct",
                              "light", "lighting", "sss", "subsurface", "coat", "sheen", "env", "background",
                              "reflect", "refract", "caustic", "selfillum", "illum"};

std::vector<std::string> words(const std::string& s) {
  std::vector<std::string> w;
  std::string cur;
  for (char c : s) {
    if (c == '.' || c == '_' || c == '-' || c == ' ' || std::isdigit((unsigned char)c)) {
      if (!cur.empty()) w.push_back(cur);
      cur.clear();
    } else {
      cur += (char)std::tolower((unsigned char)c);
    }
  }
  if (!cur.empty()) w.push_back(cur);
  return w;
}

// "data:<why>", "colour:<why>" or "" for a name component.
std::string match(const std::string& comp) {
  std::string l = lower(comp);
  for (auto& w : words(comp))
    for (const char* d : kDataWords)
      if (w == d) return std::string("data:") + d;
  for (const char* d : kDataParts)
    if (l.find(d) != std::string::npos) return std::string("data:") + d;
  for (auto& w : words(comp))
    for (const char* c : kColourWords)
      if (w == c) return std::string("colour:") + c;
  for (const char* c : kColourParts)
    if (l.find(c) != std::string::npos) return std::string("colour:") + c;
  return "";
}

}  // namespace

LayerKind classify_layer(const std::string& layer, bool has_rgb, const AovRules& rules, std::string* reason) {
  auto in = [&](const std::vector<std::string>& v) { return std::find(v.begin(), v.end(), layer) != v.end(); };
  if (in(rules.data)) { if (reason) *reason = "--data-layers"; return LayerKind::Data; }
  if (!has_rgb) {
    if (in(rules.colour)) throw UsageError("--colour-layers " + layer + ": the layer has no R, G, B channels");
    if (reason) *reason = "no R,G,B channels";
    return LayerKind::Data;
  }
  if (in(rules.colour)) { if (reason) *reason = "--colour-layers"; return LayerKind::Colour; }
  // the pass name (last component) decides; else the whole layer name
  size_t d = layer.find_last_of('.');
  std::string last = d == std::string::npos ? layer : layer.substr(d + 1);
  std::string m = match(last);
  if (m.empty() && d != std::string::npos) m = match(layer);
  if (m.empty()) { if (reason) *reason = "unclassified (pass-through; --colour-layers to defocus it)"; return LayerKind::Data; }
  bool colour = m.rfind("colour:", 0) == 0;
  if (reason) *reason = "name contains \"" + m.substr(m.find(':') + 1) + "\"";
  return colour ? LayerKind::Colour : LayerKind::Data;
}

std::vector<AovLayer> find_layers(const RenderPass& pass, const AovRules& rules) {
  std::vector<AovLayer> layers;
  std::map<std::string, size_t> at;
  for (size_t i = 0; i < pass.extra.size(); ++i) {
    const std::string& n = pass.extra[i].name;
    std::string l = layer_of(n);
    if (l.empty()) l = n;  // a bare channel is its own (data) layer
    auto it = at.find(l);
    if (it == at.end()) {
      it = at.emplace(l, layers.size()).first;
      layers.push_back({});
      layers.back().name = l;
    }
    AovLayer& L = layers[it->second];
    L.channels.push_back((int)i);
    std::string suf = n.size() > l.size() ? n.substr(l.size() + 1) : "";
    if (suf == "R") L.r = (int)i;
    else if (suf == "G") L.g = (int)i;
    else if (suf == "B") L.b = (int)i;
    else if (suf == "A") L.a = (int)i;
  }
  for (auto& o : rules.colour)
    if (!at.count(o)) throw UsageError("--colour-layers " + o + ": no such layer in " + pass.path);
  for (auto& L : layers) {
    bool rgb = L.r >= 0 && L.g >= 0 && L.b >= 0;
    L.kind = classify_layer(L.name, rgb, rules, &L.reason);
  }
  return layers;
}

}  // namespace bokeh::pipeline
