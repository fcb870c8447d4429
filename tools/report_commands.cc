// cfrp-inspect report (being written).
#include "tools/commands.h"

namespace cfrp::tools {

void add_report_commands(CLI::App& /*app*/) {}

}  // namespace cfrp::tools
