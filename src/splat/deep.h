// Deep input: each pixel's samples (front to back) as the two particle planes
// the renderer takes (FrameInput::rgba/z and FrameInput::behind_rgba/z).
// Rule (docs/renderer.md, "Deep input"): the front surface is the front-most
// sample and every sample behind it whose signed sprite radius is within
// max(1.5 px, |R0| / 3) of the front one's R0 (about one depth layer): their
// front-to-back "over" composite, at the depth of the first.  Everything
// behind that is the next surface: the "over" composite of the remaining
// samples, at the depth of its first sample, with its own colour (not dimmed
// by the front: the layered compositor does the occlusion).  So a pixel's two
// particles add up to the front group plus the rear group, each sample
// counted once with its own premultiplied colour.
#pragma once
#include <cstdint>
#include <vector>

#include "lens/lens.h"

namespace bokeh {

struct DeepPlanes {
  std::vector<float> front_rgba, front_z;    // width * height (x4): particle grid 0
  std::vector<float> behind_rgba, behind_z;  // the surface behind; rgba 0 where nothing is behind
  long samples = 0;           // samples read
  long pixels_behind = 0;     // pixels with a surface behind the front one
  long merged_front = 0;      // samples merged into a front surface (within its layer)
  long dropped = 0;           // samples with NaN / Inf colour, left out
  long empty = 0;             // pixels without a sample (transparent, at infinity)
  int max_samples = 0;        // most samples in one pixel
};

// The minimum radius gap (px) between the front surface and what lies behind
// it; below it (or below a third of the front's |R|) samples are one surface.
constexpr float kDeepSurfaceGap = 1.5f;

// `offset` (width * height + 1 entries), `rgba` (4 per sample, premultiplied)
// and planar `z` (scene units, +inf allowed) as in RenderPass::deep_*, the
// samples of each pixel sorted front to back.
DeepPlanes split_deep(const std::vector<uint32_t>& offset, const std::vector<float>& rgba,
                      const std::vector<float>& z, int width, int height, const Camera& cam, int full_width);

}  // namespace bokeh
