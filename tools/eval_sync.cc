// cfrp-inspect eval sync (being written).
#include "tools/commands.h"

namespace cfrp::tools {

void add_eval_sync_command(CLI::App& /*eval*/) {}

}  // namespace cfrp::tools
