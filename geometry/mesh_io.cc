// Placeholder until the loader lands; see geometry/mesh.h for the contract.
#include "geometry/mesh.h"
