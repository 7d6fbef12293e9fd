#include "common/secret_file.h"

#include <sys/stat.h>

#include <cerrno>
#include <cstring>
#include <fstream>

namespace brickray {

Result<std::string> readSecretFile(const std::string& path, const std::string& option) {
  struct stat st {};
  if (stat(path.c_str(), &st) != 0) return notFound(option + ": cannot read '" + path + "': " + std::strerror(errno));
  if (st.st_mode & (S_IRWXG | S_IRWXO))
    return Error{ErrorCode::kPermissionDenied, option + ": '" + path +
                                                   "' is readable or writable by others; chmod 600 it (it holds a secret)"};
  std::ifstream f(path);
  std::string line;
  std::getline(f, line);
  while (!line.empty() && (line.back() == '\r' || line.back() == ' ')) line.pop_back();
  if (line.empty()) return invalidArgument(option + ": '" + path + "' holds no secret (its first line is empty)");
  return line;
}

}  // namespace brickray
