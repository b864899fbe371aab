#include "beliefdrive/learn_data/model_config.h"

#include <cmath>
#include <set>
#include <stdexcept>

#include <fmt/format.h>
#include <yaml-cpp/yaml.h>

#include "beliefdrive/io/error.h"
#include "beliefdrive/io/yaml.h"

namespace beliefdrive::learn {

std::vector<vehicle::PiVariable> ModelConfig::EffectivePi() const {
  if (structure.large_q) return {vehicle::kAllPi.begin(), vehicle::kAllPi.end()};
  return structure.pi;
}

bool ModelConfig::HasInitNetwork() const {
  if (init.tau < 0.0) return false;
  const bool ilstm = architecture.mean == NetKind::kILstm || architecture.uncertainty == NetKind::kILstm;
  return ilstm || init.p0 == P0Mode::kPredicted;
}

namespace {

bool Fail(std::string* error, const std::string& message) {
  if (error != nullptr) *error = message;
  return false;
}

}  // namespace

bool ModelConfig::IsValid(std::string* error) const {
  const auto& s = structure;
  const auto& a = architecture;
  if (!(dt > 0.0) || !std::isfinite(dt)) return Fail(error, "dt must be positive");
  if (!s.use_G && !s.use_Qprime)
    return Fail(error, "structure: at least one of use_G and use_Qprime must be true (Q would be zero)");
  if (!s.parametric && (s.use_A || s.use_G))
    return Fail(error, "structure: parametric = false (No P) has no parametric Jacobians: set use_A and use_G to false");
  if (!s.parametric && s.prior_inputs && s.dynamics == Dynamics::kVehicle)
    return Fail(error, "structure.prior_inputs: without a parametric component (parametric = false, No P) nothing "
                       "parametric may reach the networks: set prior_inputs to false");
  if (s.dynamics == Dynamics::kConstantVelocity) {
    if (a.mean != NetKind::kNone) return Fail(error, "constant_velocity dynamics takes no mean network (architecture.mean: none)");
    if (s.use_G) return Fail(error, "constant_velocity dynamics has no force model: set use_G false (use_Qprime true)");
  }
  if (s.use_G) {
    const auto pi = EffectivePi();
    if (pi.empty()) return Fail(error, "structure.pi is empty but use_G is true");
    if (pi.size() > vehicle::kAllPi.size()) return Fail(error, "structure.pi has more than 16 entries");
    std::set<std::pair<int, int>> seen;
    for (const auto& v : pi) {
      if (v.kind == vehicle::PiVariable::Kind::kState) {
        if (v.index < 0 || v.index >= vehicle::kStateSize) return Fail(error, "structure.pi: state index out of range");
        for (int b : vehicle::kBeliefStateIndex)
          if (b == v.index) return Fail(error, fmt::format("structure.pi: {} is in x~, not a noise input", PiName(v)));
      } else if (v.index < 0 || v.index >= vehicle::kForceSize) {
        return Fail(error, "structure.pi: force index out of range");
      }
      if (!seen.insert({static_cast<int>(v.kind), v.index}).second)
        return Fail(error, fmt::format("structure.pi: {} listed twice", PiName(v)));
    }
  }
  if (s.combined) {
    if (a.mean != a.uncertainty) return Fail(error, "structure.combined needs architecture.mean == architecture.uncertainty");
    if (a.mean == NetKind::kNone) return Fail(error, "structure.combined needs a network (not none)");
  }
  if (init.p0 == P0Mode::kPredicted && init.tau < 0.0)
    return Fail(error, "init.p0 = predicted needs the init network (tau >= 0)");
  if (!(init.p0_fixed > 0.0)) return Fail(error, "init.p0_fixed must be positive (P0 must be positive definite)");
  if (!(init.p0_scale > 0.0)) return Fail(error, "init.p0_scale must be positive");
  if (!std::isfinite(init.tau)) return Fail(error, "init.tau must be finite (negative for none)");
  if (!(loss.c_pi >= 0.0)) return Fail(error, "loss.c_pi must be >= 0");
  if (!(loss.jitter > 0.0)) return Fail(error, "loss.jitter must be positive");
  const auto& z = sizes;
  if (z.predictor_hidden < 1) return Fail(error, "sizes.predictor_hidden must be >= 1");
  if (z.output_width < 1) return Fail(error, "sizes.output_width must be >= 1");
  if (z.output_depth < 0) return Fail(error, "sizes.output_depth must be >= 0");
  if (z.init_hidden < 1) return Fail(error, "sizes.init_hidden must be >= 1");
  if (z.init_output < 0) return Fail(error, "sizes.init_output must be >= 0");
  for (int w : z.fnn_widths)
    if (w < 1) return Fail(error, "sizes.fnn_widths entries must be >= 1");
  if (!(delay.rpm_reference > 0.0) || !std::isfinite(delay.rpm_reference))
    return Fail(error, "delay.rpm_reference must be positive");
  for (int w : delay.widths)
    if (w < 1) return Fail(error, "delay.widths entries must be >= 1");
  const auto& t = training;
  if (t.epochs < 1) return Fail(error, "training.epochs must be >= 1");
  if (t.batch < 1) return Fail(error, "training.batch must be >= 1");
  if (!(t.lr > 0.0)) return Fail(error, "training.lr must be positive");
  if (t.step_epochs < 1) return Fail(error, "training.step_epochs must be >= 1");
  if (!(t.step_gamma > 0.0)) return Fail(error, "training.step_gamma must be positive");
  if (!std::isfinite(t.clip)) return Fail(error, "training.clip must be finite");
  if (!(t.ema_decay >= 0.0 && t.ema_decay < 1.0)) return Fail(error, "training.ema_decay must lie in [0, 1)");
  if (t.groups < 1) return Fail(error, "training.groups must be >= 1");
  return true;
}

std::string_view NetKindName(NetKind k) {
  switch (k) {
    case NetKind::kILstm: return "ilstm";
    case NetKind::kLstm: return "lstm";
    case NetKind::kFnn: return "fnn";
    case NetKind::kNone: return "none";
  }
  return "unknown";
}

std::string_view LossModeName(LossMode m) {
  switch (m) {
    case LossMode::kBaseline: return "baseline";
    case LossMode::kLess: return "less";
    case LossMode::kFull: return "full";
    case LossMode::kTrainAll: return "ta";
    case LossMode::kTrainAllFull: return "ta_full";
  }
  return "unknown";
}

std::string_view EngineDelayName(EngineDelay e) {
  switch (e) {
    case EngineDelay::kParametric: return "parametric";
    case EngineDelay::kLearned: return "learned";
    case EngineDelay::kNone: return "none";
  }
  return "unknown";
}

std::string_view SteerDelayName(SteerDelay s) {
  switch (s) {
    case SteerDelay::kParametric: return "parametric";
    case SteerDelay::kLearned: return "learned";
  }
  return "unknown";
}

namespace {

std::string_view DynamicsName(Dynamics d) { return d == Dynamics::kVehicle ? "vehicle" : "constant_velocity"; }
std::string_view P0Name(P0Mode m) {
  switch (m) {
    case P0Mode::kFixed: return "fixed";
    case P0Mode::kMeta: return "meta";
    case P0Mode::kPredicted: return "predicted";
  }
  return "unknown";
}

vehicle::PiVariable ParsePi(const io::YamlNode& node) {
  const std::string name = node.String();
  for (int k = 0; k < vehicle::kStateSize; ++k)
    if (name == vehicle::kStateNames[k]) return {vehicle::PiVariable::Kind::kState, k};
  for (int k = 0; k < vehicle::kForceSize; ++k)
    if (name == vehicle::kForceNames[k]) return {vehicle::PiVariable::Kind::kForce, k};
  node.Fail(fmt::format("'{}' is neither a state nor a force name", name));
}

}  // namespace

std::string_view ScheduleName(Schedule s) {
  switch (s) {
    case Schedule::kConstant: return "constant";
    case Schedule::kStep: return "step";
    case Schedule::kCosine: return "cosine";
  }
  return "unknown";
}

std::string PiName(const vehicle::PiVariable& v) {
  if (v.kind == vehicle::PiVariable::Kind::kState)
    return v.index >= 0 && v.index < vehicle::kStateSize ? vehicle::kStateNames[v.index] : "?";
  return v.index >= 0 && v.index < vehicle::kForceSize ? vehicle::kForceNames[v.index] : "?";
}

namespace {

ModelConfig ModelConfigFromYaml(const io::YamlNode& document) {
  ModelConfig c;
  if (document.IsNull()) return c;  // an empty file: every default
  io::YamlMap top = document.Map();
  top.Get("name", c.name);
  top.Get("dt", c.dt);
  {
    io::YamlMap s = top.Section("structure");
    if (auto n = s.Find("dynamics"))
      c.structure.dynamics = n->Enum<Dynamics>({{"vehicle", Dynamics::kVehicle}, {"constant_velocity", Dynamics::kConstantVelocity}});
    s.Get("force_space", c.structure.force_space);
    s.Get("parametric", c.structure.parametric);
    s.Get("use_A", c.structure.use_A);
    s.Get("use_G", c.structure.use_G);
    s.Get("predict_q", c.structure.use_G);  // alias
    s.Get("use_Qprime", c.structure.use_Qprime);
    s.Get("predict_Qprime", c.structure.use_Qprime);  // alias
    if (auto n = s.Find("noise_form")) {
      try {
        c.structure.noise_form = belief::ParseNoiseForm(n->String());
      } catch (const std::invalid_argument& e) {
        n->Fail(e.what());
      }
    }
    s.Get("large_q", c.structure.large_q);
    if (auto n = s.Find("pi")) {
      c.structure.pi.clear();
      for (const io::YamlNode& name : n->Sequence()) c.structure.pi.push_back(ParsePi(name));
    }
    s.Get("prior_inputs", c.structure.prior_inputs);
    s.Get("combined", c.structure.combined);
    s.Finish();
  }
  {
    io::YamlMap s = top.Section("architecture");
    auto kind = [](const io::YamlNode& n) {
      return n.Enum<NetKind>({{"ilstm", NetKind::kILstm}, {"lstm", NetKind::kLstm}, {"fnn", NetKind::kFnn}, {"none", NetKind::kNone}});
    };
    if (auto n = s.Find("mean")) c.architecture.mean = kind(*n);
    if (auto n = s.Find("uncertainty")) c.architecture.uncertainty = kind(*n);
    s.Finish();
  }
  {
    io::YamlMap s = top.Section("init");
    if (auto n = s.Find("p0"))
      c.init.p0 = n->Enum<P0Mode>({{"fixed", P0Mode::kFixed}, {"meta", P0Mode::kMeta}, {"predicted", P0Mode::kPredicted}});
    if (auto n = s.Find("p0_form")) c.init.p0_diagonal = n->Enum<bool>({{"diagonal", true}, {"full", false}});
    s.Get("p0_fixed", c.init.p0_fixed);
    s.Get("p0_scale", c.init.p0_scale);
    if (auto n = s.Find("tau")) {
      if (n->IsScalar() && (n->Scalar() == "none" || n->Scalar() == "None")) {
        c.init.tau = -1.0;
      } else {
        c.init.tau = n->Number();
        if (c.init.tau < 0.0) n->Fail("expected seconds >= 0 or none");
      }
    }
    s.Finish();
  }
  {
    io::YamlMap s = top.Section("loss");
    if (auto n = s.Find("mode"))
      c.loss.mode = n->Enum<LossMode>({{"baseline", LossMode::kBaseline}, {"less", LossMode::kLess}, {"full", LossMode::kFull},
                                       {"ta", LossMode::kTrainAll}, {"ta_full", LossMode::kTrainAllFull}});
    s.Get("c_pi", c.loss.c_pi);
    s.Get("jitter", c.loss.jitter);
    s.Finish();
  }
  {
    io::YamlMap s = top.Section("sizes");
    s.Get("predictor_hidden", c.sizes.predictor_hidden);
    s.Get("output_width", c.sizes.output_width);
    s.Get("output_depth", c.sizes.output_depth);
    s.Get("init_hidden", c.sizes.init_hidden);
    s.Get("init_output", c.sizes.init_output);
    s.Get("fnn_widths", c.sizes.fnn_widths);
    s.Finish();
  }
  {
    io::YamlMap s = top.Section("delay");
    if (auto n = s.Find("engine"))
      c.delay.engine = n->Enum<EngineDelay>(
          {{"parametric", EngineDelay::kParametric}, {"learned", EngineDelay::kLearned}, {"none", EngineDelay::kNone}});
    if (auto n = s.Find("steer"))
      c.delay.steer = n->Enum<SteerDelay>({{"parametric", SteerDelay::kParametric}, {"learned", SteerDelay::kLearned}});
    s.Get("rpm_reference", c.delay.rpm_reference);
    s.Get("widths", c.delay.widths);
    s.Finish();
  }
  {
    io::YamlMap s = top.Section("training");
    s.Get("epochs", c.training.epochs);
    s.Get("batch", c.training.batch);
    s.Get("lr", c.training.lr);
    if (auto n = s.Find("schedule"))
      c.training.schedule =
          n->Enum<Schedule>({{"constant", Schedule::kConstant}, {"step", Schedule::kStep}, {"cosine", Schedule::kCosine}});
    s.Get("step_epochs", c.training.step_epochs);
    s.Get("step_gamma", c.training.step_gamma);
    s.Get("clip", c.training.clip);
    s.Get("ema_decay", c.training.ema_decay);
    s.Get("groups", c.training.groups);
    s.Get("group_lookahead", c.training.group_lookahead);
    s.Get("float32", c.training.float32);
    s.Get("seed", c.training.seed);
    s.Get("train_fit_constants", c.training.train_fit_constants);
    s.Finish();
  }
  top.Finish();
  std::string error;
  if (!c.IsValid(&error)) throw io::InputError(document.source(), "", error);
  return c;
}

}  // namespace

ModelConfig ParseModelConfigYaml(const std::string& text, const std::string& source) {
  return ModelConfigFromYaml(io::ParseYaml(text, source));
}

ModelConfig LoadModelConfigYaml(const std::string& path) { return ModelConfigFromYaml(io::LoadYamlFile(path)); }

std::string ModelConfigToYaml(const ModelConfig& c) {
  YAML::Emitter out;
  out.SetDoublePrecision(17);
  out << YAML::BeginMap;
  out << YAML::Key << "name" << YAML::Value << c.name;
  out << YAML::Key << "dt" << YAML::Value << c.dt;
  out << YAML::Key << "structure" << YAML::Value << YAML::BeginMap;
  out << YAML::Key << "dynamics" << YAML::Value << std::string(DynamicsName(c.structure.dynamics));
  out << YAML::Key << "force_space" << YAML::Value << c.structure.force_space;
  out << YAML::Key << "parametric" << YAML::Value << c.structure.parametric;
  out << YAML::Key << "use_A" << YAML::Value << c.structure.use_A;
  out << YAML::Key << "use_G" << YAML::Value << c.structure.use_G;
  out << YAML::Key << "use_Qprime" << YAML::Value << c.structure.use_Qprime;
  out << YAML::Key << "noise_form" << YAML::Value << std::string(belief::NoiseFormName(c.structure.noise_form));
  out << YAML::Key << "large_q" << YAML::Value << c.structure.large_q;
  out << YAML::Key << "pi" << YAML::Value << YAML::Flow << YAML::BeginSeq;
  for (const auto& v : c.structure.pi) out << PiName(v);
  out << YAML::EndSeq;
  out << YAML::Key << "prior_inputs" << YAML::Value << c.structure.prior_inputs;
  out << YAML::Key << "combined" << YAML::Value << c.structure.combined;
  out << YAML::EndMap;
  out << YAML::Key << "architecture" << YAML::Value << YAML::BeginMap;
  out << YAML::Key << "mean" << YAML::Value << std::string(NetKindName(c.architecture.mean));
  out << YAML::Key << "uncertainty" << YAML::Value << std::string(NetKindName(c.architecture.uncertainty));
  out << YAML::EndMap;
  out << YAML::Key << "init" << YAML::Value << YAML::BeginMap;
  out << YAML::Key << "p0" << YAML::Value << std::string(P0Name(c.init.p0));
  out << YAML::Key << "p0_form" << YAML::Value << (c.init.p0_diagonal ? "diagonal" : "full");
  out << YAML::Key << "p0_fixed" << YAML::Value << c.init.p0_fixed;
  out << YAML::Key << "p0_scale" << YAML::Value << c.init.p0_scale;
  if (c.init.tau < 0.0) out << YAML::Key << "tau" << YAML::Value << "none";
  else out << YAML::Key << "tau" << YAML::Value << c.init.tau;
  out << YAML::EndMap;
  out << YAML::Key << "loss" << YAML::Value << YAML::BeginMap;
  out << YAML::Key << "mode" << YAML::Value << std::string(LossModeName(c.loss.mode));
  out << YAML::Key << "c_pi" << YAML::Value << c.loss.c_pi;
  out << YAML::Key << "jitter" << YAML::Value << c.loss.jitter;
  out << YAML::EndMap;
  out << YAML::Key << "sizes" << YAML::Value << YAML::BeginMap;
  out << YAML::Key << "predictor_hidden" << YAML::Value << c.sizes.predictor_hidden;
  out << YAML::Key << "output_width" << YAML::Value << c.sizes.output_width;
  out << YAML::Key << "output_depth" << YAML::Value << c.sizes.output_depth;
  out << YAML::Key << "init_hidden" << YAML::Value << c.sizes.init_hidden;
  out << YAML::Key << "init_output" << YAML::Value << c.sizes.init_output;
  out << YAML::Key << "fnn_widths" << YAML::Value << YAML::Flow << c.sizes.fnn_widths;
  out << YAML::EndMap;
  out << YAML::Key << "delay" << YAML::Value << YAML::BeginMap;
  out << YAML::Key << "engine" << YAML::Value << std::string(EngineDelayName(c.delay.engine));
  out << YAML::Key << "steer" << YAML::Value << std::string(SteerDelayName(c.delay.steer));
  out << YAML::Key << "rpm_reference" << YAML::Value << c.delay.rpm_reference;
  out << YAML::Key << "widths" << YAML::Value << YAML::Flow << c.delay.widths;
  out << YAML::EndMap;
  out << YAML::Key << "training" << YAML::Value << YAML::BeginMap;
  out << YAML::Key << "epochs" << YAML::Value << c.training.epochs;
  out << YAML::Key << "batch" << YAML::Value << c.training.batch;
  out << YAML::Key << "lr" << YAML::Value << c.training.lr;
  out << YAML::Key << "schedule" << YAML::Value << std::string(ScheduleName(c.training.schedule));
  out << YAML::Key << "step_epochs" << YAML::Value << c.training.step_epochs;
  out << YAML::Key << "step_gamma" << YAML::Value << c.training.step_gamma;
  out << YAML::Key << "clip" << YAML::Value << c.training.clip;
  out << YAML::Key << "ema_decay" << YAML::Value << c.training.ema_decay;
  out << YAML::Key << "groups" << YAML::Value << c.training.groups;
  out << YAML::Key << "group_lookahead" << YAML::Value << c.training.group_lookahead;
  out << YAML::Key << "float32" << YAML::Value << c.training.float32;
  out << YAML::Key << "seed" << YAML::Value << c.training.seed;
  out << YAML::Key << "train_fit_constants" << YAML::Value << c.training.train_fit_constants;
  out << YAML::EndMap;
  out << YAML::EndMap;
  return std::string(out.c_str()) + "\n";
}

}  // namespace beliefdrive::learn
