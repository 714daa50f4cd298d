#include "cli/commands.h"
#include "core/error.h"
namespace bokeh {
int cmd_trace(int, char**) { throw Error("this build has no ray tracer"); }
}  // namespace bokeh
