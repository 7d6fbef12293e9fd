// The --tls-* options every brickray process takes (header-only: its users link CLI11). A
// server presents --tls-cert/--tls-key on its TCP ports; every process verifies the servers
// it calls over TCP against --tls-ca. Unix sockets stay plain (they never leave the machine).
#pragma once

#include <CLI/CLI.hpp>

#include <string>

#include "common/error.h"
#include "proto/grpc_util.h"

namespace brickray {

struct TlsFiles {
  std::string cert, key, ca;
};

inline void addTlsOptions(CLI::App& app, TlsFiles& files, bool server) {
  if (server) {
    app.add_option("--tls-cert", files.cert, "PEM certificate chain this server presents on its TCP ports (TLS)");
    app.add_option("--tls-key", files.key, "PEM private key of --tls-cert (keep it mode 0600)");
  }
  app.add_option("--tls-ca", files.ca,
                 "PEM CA certificate: servers called over TCP must present a certificate it signed (TLS); without "
                 "it, TCP calls are plain");
}

inline Status applyTls(const TlsFiles& files) {
  if (files.cert.empty() != files.key.empty())
    return invalidArgument(files.cert.empty() ? "--tls-key needs --tls-cert" : "--tls-cert needs --tls-key");
  if (!files.cert.empty())
    if (Status s = useTlsServerCertificate(files.cert, files.key); !s) return s;
  if (!files.ca.empty())
    if (Status s = useTlsCa(files.ca); !s) return s;
  return okStatus();
}

}  // namespace brickray
