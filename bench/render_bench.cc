#include <cstdio>

#include "bench/benches.h"

namespace cfrp::bench {

int run_render(int, char**) {
  std::fprintf(stderr, "cfrp-bench render: not built yet\n");
  return 1;
}

}  // namespace cfrp::bench
