#include "beliefdrive/learn_data/model_file.h"

#include <cmath>
#include <fstream>
#include <sstream>
#include <stdexcept>

#include <fmt/format.h>

#include "beliefdrive/io/atomic_file.h"
#include "beliefdrive/io/error.h"
#include "beliefdrive/io/yaml.h"
#include "beliefdrive/math/hash.h"

namespace beliefdrive::learn {

const NamedArray* ModelFile::Find(const std::string& name) const {
  for (const auto& a : arrays)
    if (a.name == name) return &a;
  return nullptr;
}

uint64_t Fnv1a64(const std::string& bytes) { return math::Fnv1a64(bytes); }

std::string SerializeModelFile(const ModelFile& file) {
  const std::string config = ModelConfigToYaml(file.config);
  const std::string params = vehicle::ParamsToYaml(file.params);
  std::string out = fmt::format("beliefdrive-model {}\nconfig {}\n", ModelFile::kVersion, config.size());
  out += config;
  out += fmt::format("params {}\n", params.size());
  out += params;
  std::string provenance = file.provenance;
  if (!provenance.empty() && provenance.back() != '\n') provenance += '\n';
  out += fmt::format("provenance {}\n", provenance.size());
  out += provenance;
  out += fmt::format("arrays {}\n", file.arrays.size());
  for (const auto& a : file.arrays) {
    out += fmt::format("{} {}", a.name, a.shape.size());
    for (int64_t d : a.shape) out += fmt::format(" {}", d);
    for (double v : a.values) out += fmt::format(" {}", v);
    out += "\n";
  }
  out += fmt::format("checksum {:016x}\n", Fnv1a64(out));
  return out;
}

namespace {

/// Reads "<key> <n>\n" then n bytes, advancing pos.
std::string ReadBlock(const std::string& text, std::size_t& pos, const std::string& key, const std::string& source) {
  const std::size_t eol = text.find('\n', pos);
  if (eol == std::string::npos) throw io::InputError(source, key, "file truncated");
  std::istringstream line(text.substr(pos, eol - pos));
  std::string k;
  std::size_t n = 0;
  if (!(line >> k >> n) || k != key) throw io::InputError(source, key, fmt::format("expected '{} <bytes>'", key));
  pos = eol + 1;
  if (pos + n > text.size()) throw io::InputError(source, key, "file truncated");
  std::string block = text.substr(pos, n);
  pos += n;
  return block;
}

}  // namespace

ModelFile ParseModelFile(const std::string& text, const std::string& source) {
  // Checksum: the last line.
  if (text.empty() || text.back() != '\n') throw io::InputError(source, "", "file truncated (no final newline)");
  const std::size_t last = text.rfind('\n', text.size() - 2);
  const std::size_t body_end = last == std::string::npos ? 0 : last + 1;
  const std::string tail = text.substr(body_end);
  std::istringstream tl(tail);
  std::string word, hex;
  if (!(tl >> word >> hex) || word != "checksum" || hex.size() != 16)
    throw io::InputError(source, "checksum", "missing checksum line (file truncated?)");
  const std::string body = text.substr(0, body_end);
  if (fmt::format("{:016x}", Fnv1a64(body)) != hex)
    throw io::InputError(source, "checksum", "checksum mismatch: the file is corrupt or was edited");
  std::size_t pos = 0;
  const std::size_t eol = body.find('\n');
  std::istringstream head(body.substr(0, eol));
  std::string magic;
  int version = 0;
  if (!(head >> magic >> version) || magic != "beliefdrive-model")
    throw io::InputError(source, "line 1", "not a beliefdrive model file");
  if (version < 1 || version > ModelFile::kVersion)
    throw io::InputError(source, "line 1",
                         fmt::format("unsupported version {} (this build reads 1 to {})", version, ModelFile::kVersion));
  pos = eol + 1;
  ModelFile f;
  const std::string config = ReadBlock(body, pos, "config", source);
  f.config = ParseModelConfigYaml(config, source + " (config)");
  // Files written before the delay block existed had parametric delay models (the key's default is
  // now learned): read them with their original meaning.
  const io::YamlNode root = io::ParseYaml(config, source + " (config)");
  if (!root.IsMap() || !root.Map().Has("delay")) {
    f.config.delay.engine = EngineDelay::kParametric;
    f.config.delay.steer = SteerDelay::kParametric;
  }
  f.params = vehicle::ParseParamsYaml(ReadBlock(body, pos, "params", source), source + " (params)");
  if (version >= 2) f.provenance = ReadBlock(body, pos, "provenance", source);
  std::istringstream rest(body.substr(pos));
  std::string key;
  std::size_t count = 0;
  if (!(rest >> key >> count) || key != "arrays") throw io::InputError(source, "arrays", "expected 'arrays <count>'");
  for (std::size_t i = 0; i < count; ++i) {
    NamedArray a;
    std::size_t ndim = 0;
    if (!(rest >> a.name >> ndim) || ndim > 8) throw io::InputError(source, fmt::format("array {}", i), "bad header");
    int64_t n = 1;
    for (std::size_t d = 0; d < ndim; ++d) {
      int64_t s = 0;
      if (!(rest >> s) || s < 0) throw io::InputError(source, "array " + a.name, "bad shape");
      a.shape.push_back(s);
      n *= s;
    }
    a.values.resize(static_cast<std::size_t>(n));
    for (auto& v : a.values) {
      std::string tok;
      if (!(rest >> tok)) throw io::InputError(source, "array " + a.name, "fewer values than the shape needs");
      try {
        std::size_t used = 0;
        v = std::stod(tok, &used);
        if (used != tok.size()) throw std::invalid_argument(tok);
      } catch (const std::exception&) {
        throw io::InputError(source, "array " + a.name, fmt::format("'{}' is not a number", tok));
      }
      if (!std::isfinite(v)) throw io::InputError(source, "array " + a.name, "non-finite value");
    }
    f.arrays.push_back(std::move(a));
  }
  std::string extra;
  if (rest >> extra) throw io::InputError(source, "arrays", "unexpected data after the last array");
  if (const NamedArray* g = f.Find(kRollGainArray)) {
    if (g->shape != std::vector<int64_t>{1})
      throw io::InputError(source, std::string("array ") + kRollGainArray, "shape must be [1]");
    if (!(g->values[0] >= 0.0))
      throw io::InputError(source, std::string("array ") + kRollGainArray,
                           fmt::format("the side-slope noise gain must be >= 0 (got {})", g->values[0]));
  }
  return f;
}

double RollGain(const ModelFile& file) {
  const NamedArray* g = file.Find(kRollGainArray);
  return g == nullptr ? 0.0 : g->values.at(0);
}

void SaveModelFile(const ModelFile& file, const std::string& path) {
  const std::string text = SerializeModelFile(file);
  // What we write, we can read back: the loader's checks run before the file exists, so a
  // trainer never leaves a model behind that `eval` or the runtime would refuse.
  try {
    ParseModelFile(text, path);
  } catch (const io::InputError& e) {
    throw std::runtime_error(fmt::format("refusing to write {}: the loader would reject it: {}", path, e.what()));
  }
  io::WriteFileAtomically(path, text);
}

ModelFile LoadModelFile(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw io::InputError(path, "", "cannot open file");
  std::stringstream ss;
  ss << f.rdbuf();
  return ParseModelFile(ss.str(), path);
}

}  // namespace beliefdrive::learn
