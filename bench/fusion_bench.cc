// cfrp-bench fusion (being written).
#include <cstdio>

#include "bench/benches.h"

namespace cfrp::bench {

int run_fusion(int /*argc*/, char** /*argv*/) {
  std::fprintf(stderr, "cfrp-bench fusion: not available in this build\n");
  return 2;
}

}  // namespace cfrp::bench
