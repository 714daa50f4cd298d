#pragma once
namespace bokeh {
// Each returns the process exit status; errors are thrown as bokeh::Error
// (exit 1) or bokeh::UsageError (exit 2) and printed by main.
int cmd_render(int argc, char** argv);
int cmd_trace(int argc, char** argv);
int cmd_fit(int argc, char** argv);  // src/cli/fit_cmd.cpp (BOKEH_BUILD_CALIBRATION)
}  // namespace bokeh
