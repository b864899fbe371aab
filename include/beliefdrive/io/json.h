// Writing JSON by hand (the project's reports are small and fixed in layout): a string literal
// with escapes and a number that reads back exactly. Reading JSON goes through io::ParseYaml
// (JSON is YAML 1.2 flow syntax).
#pragma once

#include <string>
#include <string_view>

namespace beliefdrive::io {

/// `"text"` with `"` and `\` escaped and control characters as \u00XX.
std::string JsonString(std::string_view text);
/// The shortest text that reads back to the same double; `null` for NaN and infinities.
std::string JsonNumber(double v);

}  // namespace beliefdrive::io
