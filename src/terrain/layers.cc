#include "beliefdrive/terrain/layers.h"

#include <algorithm>
#include <array>

namespace beliefdrive::terrain::layers {
namespace {

constexpr std::array<std::string_view, 14> kKnown = {
    kElevation, kNormalX, kNormalY, kNormalZ, kSlope,        kRoughness, kLethal,
    kRisk,      kTrail,   kMaxSpeed, kTerrainClass, kFriction, kWater,     kCostToGo};

bool IsUserSuffixChar(char ch) {
  return (ch >= 'a' && ch <= 'z') || (ch >= 'A' && ch <= 'Z') || (ch >= '0' && ch <= '9') || ch == '_' ||
         ch == '.' || ch == '-';
}

}  // namespace

std::span<const std::string_view> KnownLayers() { return kKnown; }

bool IsValidLayerName(std::string_view name) {
  if (std::find(kKnown.begin(), kKnown.end(), name) != kKnown.end()) return true;
  if (!name.starts_with(kUserPrefix)) return false;
  const std::string_view suffix = name.substr(kUserPrefix.size());
  return !suffix.empty() && std::all_of(suffix.begin(), suffix.end(), IsUserSuffixChar);
}

}  // namespace beliefdrive::terrain::layers
