#include "beliefdrive/belief/sigma_points.h"

#include <cmath>
#include <string>

namespace beliefdrive::belief {

bool SigmaPointOptions::IsValid(std::string* error) const {
  if (!std::isfinite(sigma_point_scale) || sigma_point_scale <= 0.0) {
    if (error != nullptr)
      *error = "sigma_point_scale must be finite and > 0, got " + std::to_string(sigma_point_scale);
    return false;
  }
  return true;
}

}  // namespace beliefdrive::belief
