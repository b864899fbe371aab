// Strict reading of YAML configuration and header files (DESIGN.md 2.5): the one reader every
// loader uses (model configs, column mappings, vehicle parameters, world files, map headers,
// dataset indices). It handles once what each loader used to spell out:
//
//   - unknown keys: YamlMap::Finish() / CheckKeys() reject every key that was not asked for,
//     naming it, its line and the allowed keys; duplicate keys are rejected as well;
//   - wrong types: YamlNode::Number(), Integer<I>(), Bool(), String(), Map(), Sequence() throw,
//     naming the field and the expected type and quoting what was found;
//   - required vs optional fields: YamlMap::Required() throws "missing field 'k'", Find() / Get()
//     leave the default in place when the key is absent or null (`key:` or `key: ~`);
//   - nested maps and sequences: every node carries its dotted path ("structure.pi[2]",
//     "trees[0].x") and its line (yaml-cpp's Mark);
//   - finite numbers: Number() rejects NaN, infinities and out-of-range values unless asked not to.
//
// Every error is an io::InputError whose what() reads
//     "<file>: [<prefix> ]line L, field '<path>': <problem>"
// (e.g. "car.yaml: line 12, field 'channels.v_x.scael': unknown field 'scael' (unknown key;
// allowed keys: column, unit, ...)"). Nothing here throws anything else for any input text.
//
// Numbers are parsed with std::from_chars (locale independent, the whole scalar must be a
// number; a leading '+' and the YAML forms .inf, -.inf, .nan are accepted); booleans follow
// yaml-cpp (true/false, yes/no, on/off in any of their YAML spellings).
//
// Typical use:
//     const io::YamlNode root = io::LoadYamlFile(path);
//     io::YamlMap top = root.Map();
//     top.Get("dt", config.dt);                        // optional, finite number
//     io::YamlMap s = top.Section("structure");        // optional nested mapping
//     s.Get("use_A", config.use_A);
//     s.Finish();                                      // unknown keys of `structure`
//     const auto seed = top.Required("seed").Integer<uint64_t>();
//     top.Finish();
#pragma once

#include <cstddef>
#include <cstdint>
#include <initializer_list>
#include <limits>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <string_view>
#include <type_traits>
#include <utility>
#include <vector>

#include "beliefdrive/io/error.h"

namespace beliefdrive::io {

class YamlNode;
class YamlMap;

/// Parses YAML text (exactly one document; an empty text is a null document).
/// @param source names the text in every error (a file path, or e.g. "<built-in mapping>").
/// @param prefix prepended to every location, e.g. "header" gives "header line 3, field 'x'".
/// @throws InputError "[prefix ]line L, column C: malformed YAML (invalid YAML syntax): <reason>",
///         and "expected one YAML document, found a second one" for a stream of several.
YamlNode ParseYaml(std::string_view text, const std::string& source, const std::string& prefix = "");
/// Reads and parses a file. @throws InputError "<path>: cannot open file" and as ParseYaml.
YamlNode LoadYamlFile(const std::string& path);

/// One node of a parsed YAML document, with the file it came from, its dotted path and its line.
/// A cheap handle: copies share the document.
class YamlNode {
 public:
  /// Finite check of Number().
  enum class Finite { kRequired, kAllowNonFinite };

  /// An empty (undefined) node; IsDefined() is false.
  YamlNode();

  bool IsDefined() const;
  bool IsNull() const;  ///< `key:`, `key: ~`, `key: null`, an empty document
  bool IsScalar() const;
  bool IsSequence() const;
  bool IsMap() const;

  /// Dotted path from the document root: "" for the root, "sizes.fnn_widths[1]".
  const std::string& path() const { return path_; }
  /// 1-based line of the node in the source (0 when unknown).
  int line() const { return line_; }
  /// The file (or other source name) given to ParseYaml.
  const std::string& source() const;
  /// "line L, field 'path'" (with the document's prefix), the location part of every error.
  std::string Location() const;

  /// The scalar's text as written. @throws InputError "expected a scalar" for maps, sequences, null.
  std::string Scalar() const;
  /// Any scalar, as text. @throws InputError "expected a string, got a mapping".
  std::string String() const;
  /// @throws InputError "expected a number, got 'abc'", or "must be finite, got .nan" (with
  ///         Finite::kRequired) for NaN, +-inf and values outside the double range.
  double Number(Finite finite = Finite::kRequired) const;
  /// A decimal integer that fits I (bool excluded).
  /// @throws InputError "expected an integer, got '3.5'" / "expected an unsigned integer, got '-3'"
  ///         / "expected an integer in [lo, hi], got 'v'".
  template <class I>
  I Integer() const;
  /// @throws InputError "expected true or false, got 'maybe'".
  bool Bool() const;
  /// The scalar mapped through `names`. @throws InputError "'x' is not one of: a, b, c".
  template <class E>
  E Enum(std::initializer_list<std::pair<std::string_view, E>> names) const;
  /// Conversion by type: bool, std::string, floating point (finite), integral, or std::vector of those.
  template <class T>
  T As() const;

  /// This node as a mapping. @throws InputError "expected a YAML mapping, got a sequence" (null
  /// and undefined nodes too; use YamlMap::Section for optional sections).
  YamlMap Map() const;
  /// The elements of a sequence, with paths "path[i]".
  /// @param expected_size when non-zero, the number of elements required ("expected 2 elements, got 3").
  /// @throws InputError "expected a sequence, got 'x'".
  std::vector<YamlNode> Sequence(std::size_t expected_size = 0) const;

  /// An InputError located at this node: "<source>: <Location()>: <problem>".
  InputError Error(const std::string& problem) const;
  [[noreturn]] void Fail(const std::string& problem) const { throw Error(problem); }

 private:
  friend class YamlMap;
  friend YamlNode ParseYaml(std::string_view, const std::string&, const std::string&);
  struct Impl;
  YamlNode(std::shared_ptr<const Impl> impl, std::string path, int line);
  /// "a mapping", "a sequence", "null" or "'text'".
  std::string Describe() const;
  std::int64_t SignedValue(std::int64_t lo, std::int64_t hi) const;
  std::uint64_t UnsignedValue(std::uint64_t hi) const;

  std::shared_ptr<const Impl> impl_;
  std::string path_;
  int line_ = 0;
};

/// The entries of one YAML mapping. Remembers which keys the loader asked for, so that Finish()
/// can reject the others; duplicate and non-scalar keys are rejected on construction.
class YamlMap {
 public:
  /// Whether `key` is present with a non-null value. Does not mark the key as known.
  bool Has(std::string_view key) const;
  /// Whether `key` is present at all (a null value included). Does not mark the key as known.
  bool Contains(std::string_view key) const;
  /// The value of `key`, or nullopt when it is absent or null. Marks the key as known.
  std::optional<YamlNode> Find(std::string_view key);
  /// The value of `key`. Marks the key as known. @throws InputError "missing field 'key'" (at the
  /// mapping's line) when it is absent or null.
  YamlNode Required(std::string_view key);
  /// Optional field: converts the value (As<T>) into `out` when present; leaves `out` otherwise.
  /// @returns whether the key was present.
  template <class T>
  bool Get(std::string_view key, T& out);
  /// Required field, converted: Required(key).As<T>().
  template <class T>
  T Require(std::string_view key) {
    return Required(key).As<T>();
  }
  /// An optional nested mapping: the mapping at `key`, or an empty one (with the path `key`) when
  /// absent or null. Marks the key. @throws InputError when present but not a mapping.
  YamlMap Section(std::string_view key);
  /// Marks keys as known without reading them (keys a loader reads only in some cases).
  void Allow(std::initializer_list<std::string_view> keys);
  /// Allow(keys), then Finish(): for loaders that validate the key set first.
  void CheckKeys(std::initializer_list<std::string_view> allowed);
  /// @throws InputError at the first key that was neither read nor allowed:
  ///         "unknown field 'k' (unknown key; allowed keys: a, b, c)".
  void Finish() const;
  /// Every entry in document order (for mappings whose keys are data, e.g. channel names). Marks
  /// every key as known.
  std::vector<std::pair<std::string, YamlNode>> Entries();

  /// The mapping itself (its path, line, Error()).
  const YamlNode& node() const { return node_; }
  std::size_t size() const { return entries_.size(); }
  bool empty() const { return entries_.empty(); }

 private:
  friend class YamlNode;
  struct Entry {
    std::string key;
    YamlNode value;
    int key_line;
  };
  explicit YamlMap(const YamlNode& node);
  const Entry* FindEntry(std::string_view key) const;
  std::string ChildPath(std::string_view key) const;

  YamlNode node_;
  std::vector<Entry> entries_;
  std::set<std::string, std::less<>> known_;
  std::vector<std::string> known_order_;  // for the "allowed keys" list, in the order asked
};

// ---- templates ----------------------------------------------------------------------------------

template <class I>
I YamlNode::Integer() const {
  static_assert(std::is_integral_v<I> && !std::is_same_v<I, bool>, "Integer<I>: I must be an integer type");
  if constexpr (std::is_signed_v<I>) {
    return static_cast<I>(SignedValue(std::numeric_limits<I>::min(), std::numeric_limits<I>::max()));
  } else {
    return static_cast<I>(UnsignedValue(std::numeric_limits<I>::max()));
  }
}

template <class E>
E YamlNode::Enum(std::initializer_list<std::pair<std::string_view, E>> names) const {
  const std::string value = String();
  for (const auto& [name, e] : names)
    if (value == name) return e;
  std::string list;
  for (const auto& entry : names) list += (list.empty() ? "" : ", ") + std::string(entry.first);
  Fail("'" + value + "' is not one of: " + list);
}

namespace detail {
template <class T>
struct IsVector : std::false_type {};
template <class T, class A>
struct IsVector<std::vector<T, A>> : std::true_type {};
}  // namespace detail

template <class T>
T YamlNode::As() const {
  if constexpr (std::is_same_v<T, bool>) {
    return Bool();
  } else if constexpr (std::is_same_v<T, std::string>) {
    return String();
  } else if constexpr (std::is_floating_point_v<T>) {
    return static_cast<T>(Number());
  } else if constexpr (std::is_integral_v<T>) {
    return Integer<T>();
  } else if constexpr (detail::IsVector<T>::value) {
    T out;
    for (const YamlNode& element : Sequence()) out.push_back(element.As<typename T::value_type>());
    return out;
  } else {
    static_assert(detail::IsVector<T>::value, "YamlNode::As<T>: unsupported type");
  }
}

template <class T>
bool YamlMap::Get(std::string_view key, T& out) {
  const std::optional<YamlNode> value = Find(key);
  if (!value) return false;
  out = value->As<T>();
  return true;
}

}  // namespace beliefdrive::io
