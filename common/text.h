// Small text helpers for command lines.
#pragma once

#include <string>
#include <vector>

namespace brickray {

// "a,b,,c" → {"a", "b", "c"}: the comma-separated items, empty ones dropped.
inline std::vector<std::string> splitList(const std::string& s) {
  std::vector<std::string> out;
  size_t start = 0;
  while (start <= s.size()) {
    const size_t end = s.find(',', start);
    const std::string item = s.substr(start, end == std::string::npos ? std::string::npos : end - start);
    if (!item.empty()) out.push_back(item);
    if (end == std::string::npos) break;
    start = end + 1;
  }
  return out;
}

}  // namespace brickray
