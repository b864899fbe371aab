#include "beliefdrive/io/yaml.h"

#include <charconv>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <system_error>

#include <fmt/format.h>
#include <yaml-cpp/eventhandler.h>
#include <yaml-cpp/yaml.h>

namespace beliefdrive::io {

namespace {

struct Document {
  std::string source;
  std::string prefix;
};

const std::string& EmptyString() {
  static const std::string empty;
  return empty;
}

int LineOf(const YAML::Node& node, int fallback) {
  const YAML::Mark m = node.Mark();
  return m.is_null() || m.line < 0 ? fallback : m.line + 1;
}

// A '+' sign is valid YAML (core schema) but not for std::from_chars; "+-1" stays invalid.
std::string_view StripPlus(std::string_view s) {
  if (s.size() > 1 && s[0] == '+' && s[1] != '+' && s[1] != '-') s.remove_prefix(1);
  return s;
}

}  // namespace

struct YamlNode::Impl {
  YAML::Node node;
  std::shared_ptr<const Document> doc;
};

YamlNode::YamlNode() = default;

YamlNode::YamlNode(std::shared_ptr<const Impl> impl, std::string path, int line)
    : impl_(std::move(impl)), path_(std::move(path)), line_(line) {}

bool YamlNode::IsDefined() const { return impl_ != nullptr && impl_->node.IsDefined(); }
bool YamlNode::IsNull() const { return impl_ == nullptr || !impl_->node.IsDefined() || impl_->node.IsNull(); }
bool YamlNode::IsScalar() const { return impl_ != nullptr && impl_->node.IsScalar(); }
bool YamlNode::IsSequence() const { return impl_ != nullptr && impl_->node.IsSequence(); }
bool YamlNode::IsMap() const { return impl_ != nullptr && impl_->node.IsMap(); }

const std::string& YamlNode::source() const { return impl_ ? impl_->doc->source : EmptyString(); }

std::string YamlNode::Location() const {
  std::string loc = impl_ ? impl_->doc->prefix : std::string();
  if (line_ > 0) loc += fmt::format("{}line {}", loc.empty() ? "" : " ", line_);
  if (!path_.empty()) loc += fmt::format("{}field '{}'", loc.empty() ? "" : ", ", path_);
  return loc;
}

InputError YamlNode::Error(const std::string& problem) const { return InputError(source(), Location(), problem); }

std::string YamlNode::Describe() const {
  if (IsNull()) return "an empty value";
  if (IsMap()) return "a mapping";
  if (IsSequence()) return "a sequence";
  std::string text = impl_->node.Scalar();
  if (text.size() > 60) text = text.substr(0, 57) + "...";
  return "'" + text + "'";
}

std::string YamlNode::Scalar() const {
  if (!IsScalar()) Fail("expected a scalar, got " + Describe());
  return impl_->node.Scalar();
}

std::string YamlNode::String() const {
  if (!IsScalar()) Fail("expected a string, got " + Describe());
  return impl_->node.Scalar();
}

double YamlNode::Number(Finite finite) const {
  if (!IsScalar()) Fail("expected a number, got " + Describe());
  const std::string& text = impl_->node.Scalar();
  const std::string_view s = StripPlus(text);
  double v = 0.0;
  if (s == ".inf" || s == ".Inf" || s == ".INF") {
    v = std::numeric_limits<double>::infinity();
  } else if (s == "-.inf" || s == "-.Inf" || s == "-.INF") {
    v = -std::numeric_limits<double>::infinity();
  } else if (s == ".nan" || s == ".NaN" || s == ".NAN") {
    v = std::numeric_limits<double>::quiet_NaN();
  } else {
    const auto [end, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
    if (ec == std::errc::result_out_of_range && end == s.data() + s.size()) {
      if (finite == Finite::kRequired) Fail(fmt::format("must be finite, got {} (outside the range of a double)", text));
      v = s.front() == '-' ? -std::numeric_limits<double>::infinity() : std::numeric_limits<double>::infinity();
    } else if (s.empty() || ec != std::errc() || end != s.data() + s.size()) {
      Fail("expected a number, got " + Describe());
    }
  }
  if (finite == Finite::kRequired && !std::isfinite(v)) Fail(fmt::format("must be finite, got {}", text));
  return v;
}

std::int64_t YamlNode::SignedValue(std::int64_t lo, std::int64_t hi) const {
  if (!IsScalar()) Fail("expected an integer, got " + Describe());
  const std::string& text = impl_->node.Scalar();
  const std::string_view s = StripPlus(text);
  std::int64_t v = 0;
  const auto [end, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  const bool whole = !s.empty() && end == s.data() + s.size();
  if (whole && ec == std::errc() && v >= lo && v <= hi) return v;
  if (whole && (ec == std::errc() || ec == std::errc::result_out_of_range))
    Fail(fmt::format("expected an integer in [{}, {}], got {}", lo, hi, Describe()));
  Fail("expected an integer, got " + Describe());
}

std::uint64_t YamlNode::UnsignedValue(std::uint64_t hi) const {
  if (!IsScalar()) Fail("expected an unsigned integer, got " + Describe());
  const std::string& text = impl_->node.Scalar();
  const std::string_view s = StripPlus(text);
  if (!s.empty() && s.front() == '-') Fail("expected an unsigned integer, got " + Describe());
  std::uint64_t v = 0;
  const auto [end, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  const bool whole = !s.empty() && end == s.data() + s.size();
  if (whole && ec == std::errc() && v <= hi) return v;
  if (whole && (ec == std::errc() || ec == std::errc::result_out_of_range))
    Fail(fmt::format("expected an unsigned integer in [0, {}], got {}", hi, Describe()));
  Fail("expected an unsigned integer, got " + Describe());
}

bool YamlNode::Bool() const {
  bool v = false;
  if (!IsScalar() || !YAML::convert<bool>::decode(impl_->node, v)) Fail("expected true or false, got " + Describe());
  return v;
}

YamlMap YamlNode::Map() const {
  if (!IsMap()) Fail("expected a YAML mapping, got " + Describe());
  return YamlMap(*this);
}

std::vector<YamlNode> YamlNode::Sequence(std::size_t expected_size) const {
  if (!IsSequence()) Fail("expected a sequence, got " + Describe());
  const YAML::Node& seq = impl_->node;
  if (expected_size != 0 && seq.size() != expected_size)
    Fail(fmt::format("expected {} elements, got {}", expected_size, seq.size()));
  std::vector<YamlNode> out;
  out.reserve(seq.size());
  std::size_t i = 0;
  for (const YAML::Node& element : seq) {
    out.push_back(YamlNode(std::make_shared<const Impl>(Impl{element, impl_->doc}), fmt::format("{}[{}]", path_, i),
                           LineOf(element, line_)));
    ++i;
  }
  return out;
}

// ---- YamlMap ------------------------------------------------------------------------------------

YamlMap::YamlMap(const YamlNode& node) : node_(node) {
  if (node_.IsNull()) return;  // an absent optional section: no entries
  if (!node_.IsMap()) node_.Fail("expected a YAML mapping, got " + node_.Describe());
  const YAML::Node& map = node_.impl_->node;
  for (const auto& kv : map) {
    const YAML::Node key = kv.first;  // copies: handles into the document
    const YAML::Node value_node = kv.second;
    const int key_line = LineOf(key, node_.line_);
    if (!key.IsScalar()) {
      YamlNode(std::make_shared<const YamlNode::Impl>(YamlNode::Impl{key, node_.impl_->doc}), node_.path_, key_line)
          .Fail("expected a scalar key, got " +
                std::string(key.IsMap() ? "a mapping" : key.IsSequence() ? "a sequence" : "an empty key"));
    }
    const std::string name = key.Scalar();
    YamlNode value(std::make_shared<const YamlNode::Impl>(YamlNode::Impl{value_node, node_.impl_->doc}), ChildPath(name),
                   LineOf(value_node, key_line));
    if (const Entry* first = FindEntry(name)) {
      YamlNode at = value;
      at.line_ = key_line;
      at.Fail(fmt::format("duplicate field '{}' (first at line {})", name, first->key_line));
    }
    entries_.push_back({name, std::move(value), key_line});
  }
}

std::string YamlMap::ChildPath(std::string_view key) const {
  return node_.path_.empty() ? std::string(key) : node_.path_ + "." + std::string(key);
}

const YamlMap::Entry* YamlMap::FindEntry(std::string_view key) const {
  for (const Entry& e : entries_)
    if (e.key == key) return &e;
  return nullptr;
}

bool YamlMap::Has(std::string_view key) const {
  const Entry* e = FindEntry(key);
  return e != nullptr && !e->value.IsNull();
}

bool YamlMap::Contains(std::string_view key) const { return FindEntry(key) != nullptr; }

void YamlMap::Allow(std::initializer_list<std::string_view> keys) {
  for (std::string_view k : keys)
    if (known_.insert(std::string(k)).second) known_order_.emplace_back(k);
}

std::optional<YamlNode> YamlMap::Find(std::string_view key) {
  Allow({key});
  const Entry* e = FindEntry(key);
  if (e == nullptr || e->value.IsNull()) return std::nullopt;
  return e->value;
}

YamlNode YamlMap::Required(std::string_view key) {
  std::optional<YamlNode> v = Find(key);
  if (!v) node_.Fail(fmt::format("missing field '{}'", key));
  return *v;
}

YamlMap YamlMap::Section(std::string_view key) {
  if (std::optional<YamlNode> v = Find(key)) return v->Map();
  const Entry* e = FindEntry(key);
  // Absent or null: an empty mapping located at the key (or at this mapping).
  YamlNode empty(std::make_shared<const YamlNode::Impl>(YamlNode::Impl{YAML::Node(YAML::NodeType::Null),
                                                                       node_.impl_ ? node_.impl_->doc : nullptr}),
                 ChildPath(key), e != nullptr ? e->key_line : node_.line_);
  if (empty.impl_->doc == nullptr) empty.impl_ = nullptr;
  return YamlMap(empty);
}

void YamlMap::CheckKeys(std::initializer_list<std::string_view> allowed) {
  Allow(allowed);
  Finish();
}

void YamlMap::Finish() const {
  for (const Entry& e : entries_) {
    if (known_.count(e.key)) continue;
    std::string list;
    for (const std::string& k : known_order_) list += (list.empty() ? "" : ", ") + k;
    YamlNode at = e.value;
    at.line_ = e.key_line;
    at.Fail(list.empty() ? fmt::format("unknown field '{}' (unknown key; this mapping takes no keys)", e.key)
                         : fmt::format("unknown field '{}' (unknown key; allowed keys: {})", e.key, list));
  }
}

std::vector<std::pair<std::string, YamlNode>> YamlMap::Entries() {
  std::vector<std::pair<std::string, YamlNode>> out;
  out.reserve(entries_.size());
  for (const Entry& e : entries_) {
    if (known_.insert(e.key).second) known_order_.push_back(e.key);
    out.emplace_back(e.key, e.value);
  }
  return out;
}

// ---- parsing ------------------------------------------------------------------------------------

namespace {

// Remembers where documents start; nothing else (the tree comes from YAML::Load).
class DocumentStarts final : public YAML::EventHandler {
 public:
  YAML::Mark last = YAML::Mark::null_mark();
  void OnDocumentStart(const YAML::Mark& mark) override { last = mark; }
  void OnDocumentEnd() override {}
  void OnNull(const YAML::Mark&, YAML::anchor_t) override {}
  void OnAlias(const YAML::Mark&, YAML::anchor_t) override {}
  void OnScalar(const YAML::Mark&, const std::string&, YAML::anchor_t, const std::string&) override {}
  void OnSequenceStart(const YAML::Mark&, const std::string&, YAML::anchor_t, YAML::EmitterStyle::value) override {}
  void OnSequenceEnd() override {}
  void OnMapStart(const YAML::Mark&, const std::string&, YAML::anchor_t, YAML::EmitterStyle::value) override {}
  void OnMapEnd() override {}
};

std::string MarkLocation(const std::string& prefix, const YAML::Mark& mark) {
  if (mark.is_null()) return prefix;
  return fmt::format("{}{}line {}, column {}", prefix, prefix.empty() ? "" : " ", mark.line + 1, mark.column + 1);
}

}  // namespace

YamlNode ParseYaml(std::string_view text, const std::string& source, const std::string& prefix) {
  auto doc = std::make_shared<const Document>(Document{source, prefix});
  const std::string owned(text);
  YAML::Node root;
  try {
    root = YAML::Load(owned);
    // A second document would be ignored by Load: reject it. (Not YAML::LoadAll: yaml-cpp 0.7
    // never returns from it on some malformed input, e.g. a lone ",".)
    std::istringstream in(owned);
    YAML::Parser parser(in);
    DocumentStarts starts;
    if (parser.HandleNextDocument(starts) && parser.HandleNextDocument(starts))
      throw InputError(source, MarkLocation(prefix, starts.last), "expected one YAML document, found a second one");
  } catch (const YAML::Exception& e) {
    throw InputError(source, MarkLocation(prefix, e.mark), "malformed YAML (invalid YAML syntax): " + e.msg);
  }
  if (!root.IsDefined()) root = YAML::Node(YAML::NodeType::Null);
  const int line = LineOf(root, 1);
  return YamlNode(std::make_shared<const YamlNode::Impl>(YamlNode::Impl{std::move(root), std::move(doc)}), "", line);
}

YamlNode LoadYamlFile(const std::string& path) {
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec)) throw InputError(path, "", "cannot open file: is a directory");
  std::ifstream f(path, std::ios::binary);
  if (!f) throw InputError(path, "", "cannot open file");
  std::ostringstream ss;
  ss << f.rdbuf();
  if (f.bad()) throw InputError(path, "", "read error");
  return ParseYaml(ss.str(), path);
}

}  // namespace beliefdrive::io
