// JSON text parsed with a nesting limit. nlohmann's parser is iterative, but copying, dumping
// and merging a value recurse once per level: text nested tens of thousands of levels deep
// (a few hundred KB) overflows the stack of whoever copies it. Metadata and scenes nest a few
// levels; anything deeper than the limit is refused by the callers.
#pragma once

#include <nlohmann/json.hpp>

#include <string>

namespace brickray {

constexpr int kMaxJsonDepth = 64;

// Parses without exceptions (a syntax error gives a discarded value, as
// json::parse(text, nullptr, false) does). Containers nested deeper than maxDepth are left
// out and `tooDeep` is set; the caller then refuses the text.
inline nlohmann::json parseJsonWithin(const std::string& text, bool& tooDeep, int maxDepth = kMaxJsonDepth) {
  using json = nlohmann::json;
  tooDeep = false;
  return json::parse(
      text,
      [&](int depth, json::parse_event_t event, json&) {
        if ((event == json::parse_event_t::object_start || event == json::parse_event_t::array_start) &&
            depth >= maxDepth) {
          tooDeep = true;
          return false;
        }
        return true;
      },
      false);
}

}  // namespace brickray
