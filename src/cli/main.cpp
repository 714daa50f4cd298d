// bokeh: a particle/splat depth-of-field renderer for render passes.
#include <cstdio>
#include <cstring>
#include <string>

#include "cli/commands.h"
#include "core/error.h"
#include "core/version.h"
#include "splat/render.h"

#ifdef BOKEH_HAVE_COMPARE
namespace bokeh {
int cmd_compare(int argc, char** argv);  // src/cli/compare_cmd.cpp
}
#endif

namespace {
void usage() {
  std::printf(
      "bokeh %s: depth of field for render passes, with a lens's bokeh\n\n"
      "usage: bokeh COMMAND [options]   (bokeh COMMAND --help for each)\n\n"
      "commands:\n"
      "  render   defocus an EXR render pass with depth\n"
      "  trace    ray-trace a scene: a pinhole pass with depth and a lens-sampled reference\n"
#ifdef BOKEH_HAVE_COMPARE
      "  compare  methods against references: speed against accuracy, a report with charts\n"
#endif
#ifdef BOKEH_HAVE_FIT
      "  fit      fit a lens file to a photograph of out-of-focus point lights\n"
#endif
      "\n"
      "example:\n"
      "  bokeh render shot.exr -o shot_dof.exr --focal-length 50 --f-stop 2 --focus-distance 3\n",
      BOKEH_VERSION);
}
}  // namespace

int main(int argc, char** argv) {
  bokeh::retain_frame_memory();  // sequences reuse their frame buffers
  if (argc < 2 || !std::strcmp(argv[1], "--help") || !std::strcmp(argv[1], "-h") || !std::strcmp(argv[1], "help")) {
    usage();
    return argc < 2 ? 2 : 0;
  }
  if (!std::strcmp(argv[1], "--version")) {
    std::printf("bokeh %s\n", BOKEH_VERSION);
    return 0;
  }
  std::string cmd = argv[1];
  try {
    if (cmd == "render") return bokeh::cmd_render(argc, argv);
    if (cmd == "trace") return bokeh::cmd_trace(argc, argv);
#ifdef BOKEH_HAVE_COMPARE
    if (cmd == "compare") return bokeh::cmd_compare(argc, argv);
#endif
#ifdef BOKEH_HAVE_FIT
    if (cmd == "fit") return bokeh::cmd_fit(argc, argv);
#endif
    std::fprintf(stderr, "bokeh ERROR: unknown command \"%s\" (commands: render, trace, compare, fit)\n", cmd.c_str());
    return 2;
  } catch (const bokeh::UsageError& e) {
    std::fprintf(stderr, "bokeh %s ERROR: %s\n", cmd.c_str(), e.what());
    return 2;
  } catch (const bokeh::Error& e) {
    std::fprintf(stderr, "bokeh %s ERROR: %s\n", cmd.c_str(), e.what());
    return 1;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bokeh %s ERROR: internal: %s\n", cmd.c_str(), e.what());
    return 3;
  }
}
