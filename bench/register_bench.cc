// cfrp-bench register (being written).
#include <cstdio>

#include "bench/benches.h"

namespace cfrp::bench {

int run_register(int /*argc*/, char** /*argv*/) {
  std::fprintf(stderr, "cfrp-bench register: not available in this build\n");
  return 2;
}

}  // namespace cfrp::bench
