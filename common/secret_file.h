// Secrets (a cluster secret, a client token) are passed by file, not argv, where other users
// see them.
#pragma once

#include <string>

#include "common/error.h"

namespace brickray {

// The file's first line, which must not be empty; the file must not be readable or writable by
// group or others (mode 0600 or stricter). Errors name `option` and the file.
Result<std::string> readSecretFile(const std::string& path, const std::string& option);

}  // namespace brickray
