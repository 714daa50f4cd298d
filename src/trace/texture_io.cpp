// Image textures through OpenImageIO.  The only file in src/trace that talks
// to OIIO; src/image has no general "read an RGB image" call yet.
#include <OpenImageIO/imageio.h>

#include <cmath>

#include "core/error.h"
#include "trace/scene.h"

namespace bokeh::trace {

std::shared_ptr<const TextureImage> load_texture_image(const std::string& path, int linear) {
  auto in = OIIO::ImageInput::open(path);
  if (!in) throw Error(path + ": cannot read image: " + OIIO::geterror());
  const OIIO::ImageSpec& spec = in->spec();
  if (spec.width < 1 || spec.height < 1 || spec.nchannels < 1) throw Error(path + ": empty image");
  const int nc = spec.nchannels;
  std::vector<float> buf((size_t)spec.width * spec.height * nc);
  if (!in->read_image(0, 0, 0, nc, OIIO::TypeDesc::FLOAT, buf.data())) throw Error(path + ": " + in->geterror());
  in->close();
  // colour space: explicit, else the file's tag, else integer data = sRGB
  bool srgb;
  if (linear >= 0) {
    srgb = linear == 0;
  } else {
    std::string cs = spec.get_string_attribute("oiio:ColorSpace");
    bool integer = spec.format.basetype == OIIO::TypeDesc::UINT8 || spec.format.basetype == OIIO::TypeDesc::UINT16;
    srgb = cs == "sRGB" || (cs.empty() && integer);
    if (cs == "Linear" || cs == "linear" || cs == "lin_srgb") srgb = false;
  }
  auto tex = std::make_shared<TextureImage>();
  tex->width = spec.width;
  tex->height = spec.height;
  tex->rgb.resize((size_t)spec.width * spec.height * 3);
  for (size_t i = 0; i < (size_t)spec.width * spec.height; ++i)
    for (int c = 0; c < 3; ++c) {
      float v = buf[i * nc + (nc >= 3 ? c : 0)];
      if (srgb) v = v <= 0.04045f ? v / 12.92f : std::pow((v + 0.055f) / 1.055f, 2.4f);
      tex->rgb[i * 3 + c] = std::isfinite(v) && v > 0 ? v : 0.f;
    }
  return tex;
}

}  // namespace bokeh::trace
