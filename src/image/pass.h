// Render passes in and out: channel discovery across parts and layers, depth
// conventions, atomic EXR writes and previews.  Only this room talks to
// OpenImageIO.
#pragma once
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

namespace bokeh {

enum class DepthMode { Z, Distance, Inverse };
DepthMode parse_depth_mode(const std::string& s);
const char* depth_mode_name(DepthMode m);

struct Channel {
  std::string name;
  std::vector<float> data;  // width * height
  bool half = false;        // stored as half in the file
  int part = 0;             // index into RenderPass::parts (the part it came from / goes to)
  // a data window of its own (RenderPass::other_window): origin and size;
  // has_window = false: the pass's (or the write's) data window
  bool has_window = false;
  int win_x = 0, win_y = 0, win_w = 0, win_h = 0;
};

// One part of the input file (multi-part EXR), for writing the output with the
// same parts.
struct PartInfo {
  std::string name;         // the part's "name" attribute ("" when unnamed)
  int width = 0, height = 0, x0 = 0, y0 = 0;
  int tile_width = 0, tile_height = 0;  // 0: scanline
  std::shared_ptr<void> metadata;       // the part's OIIO::ParamValueList (its own header attributes)
};

struct RenderPass {
  std::string path;
  int width = 0, height = 0;            // data window size
  int x0 = 0, y0 = 0;                   // data window origin
  int full_width = 0, full_height = 0;  // display window size
  int full_x = 0, full_y = 0;           // display window origin
  std::vector<float> rgba;              // 4 floats per pixel, linear; A = 1 when absent
  bool has_alpha = false;
  std::string color_names[4];           // as found in the file
  bool color_half[4] = {false, false, false, false};  // stored as half
  int color_part = 0;                   // part of the colour channels
  int depth_part = 0;                   // part of the depth channel (this file)
  std::vector<PartInfo> parts;          // every part of the file
  std::string compression;              // the colour part's compression ("" = unknown)
  std::vector<float> depth;             // raw depth as stored
  std::string depth_name;
  bool depth_half = false;              // stored as half
  std::string depth_source;             // file the depth came from
  std::vector<Channel> extra;           // every other channel, for pass-through
  // channels of parts whose data window differs from the colour's (each with
  // has_window set): passed through as they are, never rendered
  std::vector<Channel> other_window;
  // header attributes of the colour part, each as text (strings as they are,
  // numbers, vectors and matrices as OIIO prints them: "1, 0, 0, ..."), for
  // camera-from-file
  std::map<std::string, std::string> attributes;
  void* metadata = nullptr;             // owned OIIO::ParamValueList of the colour part
  // Deep input (OpenEXR deep scanline or deep tiled; docs/renderer.md, "Deep
  // input"): every pixel's samples, sorted front to back by Z (then ZBack):
  // pixel p holds samples deep_offset[p] .. deep_offset[p + 1] - 1 of
  // deep_rgba (4 floats each, premultiplied; A = 1 when absent) and deep_z
  // (depth as stored).  `rgba` then holds their flattened front-to-back "over"
  // composite (what a flat pass would hold) and `depth` the front sample's Z
  // (+inf where a pixel has no sample).
  bool deep = false;
  std::vector<uint32_t> deep_offset;    // width * height + 1
  std::vector<float> deep_rgba, deep_z;
  bool deep_has_zback = false;
  RenderPass() = default;
  RenderPass(const RenderPass&) = delete;
  RenderPass& operator=(const RenderPass&) = delete;
  RenderPass(RenderPass&& o) noexcept;
  RenderPass& operator=(RenderPass&& o) noexcept;
  ~RenderPass();
};

struct ReadOptions {
  std::string depth_channel;  // exact name; empty = discover
  std::string depth_file;     // separate depth file; empty = same file
  std::string layer;          // colour layer prefix, e.g. "ViewLayer.Combined"; empty = discover
  bool keep_extra = true;     // read the other channels for pass-through
};

// Reads a render pass, flat or deep. Throws bokeh::Error naming the file and
// what is wrong (for a missing depth channel, the list of channels found).
RenderPass read_pass(const std::string& path, const ReadOptions& opt);

// Lists "part N (name): ch, ch, ..." for `bokeh render --list-channels`.
std::string describe_channels(const std::string& path);

// Converts stored depth to planar camera z in scene units, in place, per the
// documented convention.  `fx_px` (focal length in pixels) is needed for
// Distance mode (throws if <= 0).  Returns counts of invalid (NaN, <= 0)
// values, which become +inf (treated as at infinity).
struct DepthStats {
  long invalid = 0;
  long infinite = 0;
  double zmin = 0, zmax = 0;
};
// With `deep_offset` (RenderPass::deep_offset), `depth` holds deep samples:
// pixel p's are entries deep_offset[p] .. deep_offset[p + 1] - 1.
DepthStats convert_depth(std::vector<float>& depth, int width, int height, int x0, int y0,
                         int full_width, int full_height, int full_x, int full_y, DepthMode mode,
                         double fx_px, const std::vector<uint32_t>* deep_offset = nullptr);

struct WriteOptions {
  bool half = false;  // every channel as half; otherwise each Channel::half decides
  std::string compression = "zip";
  std::map<std::string, std::string> attributes;  // our own attributes, e.g. "bokeh:lens"
  const RenderPass* source = nullptr;             // windows and metadata to carry over
  // data window origin (the size is width x height); used when set, else the source's
  bool set_origin = false;
  int x0 = 0, y0 = 0;
  // several parts: Channel::part indexes these names (with a source, its parts'
  // names are used when this is empty and the channels name several parts)
  std::vector<std::string> part_names;
  bool multipart = false;  // write one part per Channel::part
};

// Writes an EXR atomically: a temporary file beside `path`, then a rename.  A
// failure removes the temporary and leaves any existing `path` untouched.
void write_exr_atomic(const std::string& path, int width, int height,
                      const std::vector<Channel>& channels, const WriteOptions& opt);

// Writes an 8-bit sRGB PNG preview (clip to [0, 1] after `exposure` stops), atomically.
void write_preview(const std::string& path, int width, int height, const std::vector<float>& rgba,
                   float exposure = 0.f);

bool file_exists(const std::string& path);

// On SIGTERM, SIGINT or SIGHUP, remove the temporary of a write in progress
// before dying (a farm's time limit must not leave a hidden partial file).
void remove_temporaries_on_signal();

}  // namespace bokeh
