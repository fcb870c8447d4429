#include <cstdio>

#include "bench/benches.h"

namespace cfrp::bench {

int run_projector(int, char**) {
  std::fprintf(stderr, "cfrp-bench projector: not built yet\n");
  return 1;
}

}  // namespace cfrp::bench
