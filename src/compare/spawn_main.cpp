// bokeh-spawn: the small helper through which `bokeh compare` starts every
// method, so that each child's peak memory (ru_maxrss) starts from this
// program's few MiB instead of a copy of bokeh's (compare/process.h).
// Usage (by bokeh compare only): bokeh-spawn FD, FD a SOCK_SEQPACKET socket.
#include <cstdio>
#include <cstdlib>

#include "compare/process.h"

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "bokeh-spawn: started by bokeh compare, not by hand\n");
    return 2;
  }
  bokeh::compare::spawn_server_main(std::atoi(argv[1]));
}
