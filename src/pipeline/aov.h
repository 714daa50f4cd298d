// AOV layers of a render pass: which layers are colour (defocused with the
// beauty's particles) and which are data (passed through untouched or dropped).
// The rule is documented in docs/pipeline.md.
#pragma once
#include <string>
#include <vector>

#include "image/pass.h"

namespace bokeh::pipeline {

enum class LayerKind { Colour, Data };

struct AovLayer {
  std::string name;          // layer prefix without the dot ("diffuse", "ViewLayer.DiffDir"; "" = bare channels)
  LayerKind kind = LayerKind::Data;
  std::string reason;        // why: "override", "name: diffuse", "no R,G,B", "unclassified"
  int r = -1, g = -1, b = -1, a = -1;  // indices into RenderPass::extra (colour layers)
  std::vector<int> channels;           // every index into RenderPass::extra in this layer
};

struct AovRules {
  std::vector<std::string> colour;  // layer names forced to colour (--colour-layers)
  std::vector<std::string> data;    // layer names forced to data (--data-layers)
};

// The layer a channel belongs to: its name up to the last '.' ("" for none).
std::string layer_of(const std::string& channel);

// Classifies a layer name with R,G,B channels (has_rgb) or not.  The reason is
// filled in.
LayerKind classify_layer(const std::string& layer, bool has_rgb, const AovRules& rules, std::string* reason);

// Groups the pass's extra channels into layers and classifies them.
std::vector<AovLayer> find_layers(const RenderPass& pass, const AovRules& rules);

// Splits "a,b,c" (empty items dropped).
std::vector<std::string> split_list(const std::string& s);

}  // namespace bokeh::pipeline
