// Lens flags shared by the subcommands that take a lens (render, trace).
#pragma once
#include <string>
#include <vector>

#include "cli/args.h"
#include "lens/lens.h"

namespace bokeh {
void append_lens_specs(std::vector<OptSpec>& specs);
// --lens FILE / --preset NAME give the base (else `file_lens` JSON from an EXR
// header, else "ideal"); the profile, blade and cat's eye flags override it.
Lens lens_from_flags(const Args& args, const std::string* file_lens, const std::string& file_name);
}  // namespace bokeh
