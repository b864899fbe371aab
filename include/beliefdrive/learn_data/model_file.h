// The exported model file: everything the LibTorch-free runtime needs to evaluate a trained
// HybridBeliefModel, versioned and checksummed (DESIGN.md 2.5: loaders validate). No LibTorch.
//
// Format (text, UTF-8, '\n' line ends), version 2 (version 1 files, without provenance, still load):
//
//   beliefdrive-model 2
//   config <n>            followed by n bytes: ModelConfigToYaml (model_config.h)
//   params <n>            followed by n bytes: vehicle::ParamsToYaml (the trained fit constants)
//   provenance <n>        followed by n bytes: free YAML written by the trainer (data, seed, epochs,
//                         final losses, command); not interpreted by the loader
//   arrays <count>
//   <name> <ndim> <d0> .. <d(ndim-1)> <v0> <v1> ...     one line per array, row-major values,
//                                                       shortest round-trip decimal doubles
//   checksum <16 hex digits>   FNV-1a 64 of every byte before this line
//
// Array names are the torch::nn::Module parameter names (e.g. "mean.cell.weight_ih",
// "noise_log_c_sigma"); the fit constants are in `params`, not in the arrays.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "beliefdrive/learn_data/model_config.h"
#include "beliefdrive/vehicle/params.h"

namespace beliefdrive::learn {

struct NamedArray {
  std::string name;
  std::vector<int64_t> shape;
  std::vector<double> values;  ///< row-major, product(shape) entries
};

struct ModelFile {
  static constexpr int kVersion = 2;
  ModelConfig config;
  vehicle::Params<double> params;
  std::string provenance;  ///< how the model was trained (YAML text; empty for version 1 files)
  std::vector<NamedArray> arrays;
  /// nullptr when absent.
  const NamedArray* Find(const std::string& name) const;
};

/// The optional array that holds NoiseConstants::roll_gain (belief_step.h): shape [1], >= 0
/// (ParseModelFile checks both). Written only when the gain is not 0, so files without it load as
/// before.
inline constexpr const char* kRollGainArray = "noise_roll_gain";
/// Its value, 0 when the file has none.
double RollGain(const ModelFile& file);

/// FNV-1a 64-bit hash.
uint64_t Fnv1a64(const std::string& bytes);

std::string SerializeModelFile(const ModelFile& file);
/// @throws io::InputError naming `source` and the line/field: bad magic, unsupported version,
///         checksum mismatch, truncation, shape/value count mismatch, non-finite values,
///         invalid config or params.
ModelFile ParseModelFile(const std::string& text, const std::string& source);
/// Writes atomically after parsing the text back: @throws std::runtime_error ("refusing to write
/// PATH: ...") when ParseModelFile would reject it (e.g. a fit constant outside its bound).
void SaveModelFile(const ModelFile& file, const std::string& path);
ModelFile LoadModelFile(const std::string& path);

}  // namespace beliefdrive::learn
