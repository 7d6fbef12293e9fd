#include "proto/grpc_util.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <fstream>
#include <iterator>
#include <mutex>

namespace brickray {

void configureServer(grpc::ServerBuilder& builder) {
  builder.AddChannelArgument(GRPC_ARG_ALLOW_REUSEPORT, 0);
  builder.SetMaxReceiveMessageSize(kMaxMessageBytes);
  builder.SetMaxSendMessageSize(kMaxMessageBytes);
}

std::string listenFailure(const std::string& address) {
  const size_t colon = address.rfind(':');
  if (colon == std::string::npos) return "cannot listen on " + address + " (expected host:port)";
  const std::string host = address.substr(0, colon), port = address.substr(colon + 1);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(uint16_t(std::atoi(port.c_str())));
  if (inet_pton(AF_INET, host == "localhost" ? "127.0.0.1" : host.c_str(), &a.sin_addr) != 1)
    return "cannot listen on " + address;
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) return "cannot listen on " + address;
  const int r = bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a);
  const int err = errno;
  close(fd);
  if (r == 0) return "cannot listen on " + address;
  if (err == EADDRINUSE)
    return "cannot listen on " + address + ": the port is taken (" + std::strerror(err) +
           "): is another server listening there?";
  return "cannot listen on " + address + ": " + std::strerror(err);
}

namespace {

struct TlsConfig {
  std::mutex mutex;
  std::string caPem, certPem, keyPem;
};

TlsConfig& tls() {
  static TlsConfig t;
  return t;
}

Result<std::string> readPem(const std::string& path, const std::string& option) {
  std::ifstream f(path, std::ios::binary);
  if (!f) return notFound(option + ": cannot read '" + path + "'");
  std::string text((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  if (text.find("-----BEGIN ") == std::string::npos)
    return invalidArgument(option + ": '" + path + "' is not a PEM file (no -----BEGIN line)");
  return text;
}

}  // namespace

Status useTlsCa(const std::string& caFile, const std::string& option) {
  auto pem = readPem(caFile, option);
  if (!pem) return pem.error();
  if (pem->find("-----BEGIN CERTIFICATE-----") == std::string::npos)
    return invalidArgument(option + ": '" + caFile + "' holds no certificate");
  std::lock_guard<std::mutex> lock(tls().mutex);
  tls().caPem = *pem;
  return okStatus();
}

Status useTlsServerCertificate(const std::string& certFile, const std::string& keyFile) {
  auto cert = readPem(certFile, "--tls-cert");
  if (!cert) return cert.error();
  auto key = readPem(keyFile, "--tls-key");
  if (!key) return key.error();
  if (key->find("PRIVATE KEY-----") == std::string::npos)
    return invalidArgument("--tls-key: '" + keyFile + "' holds no private key");
  std::lock_guard<std::mutex> lock(tls().mutex);
  tls().certPem = *cert;
  tls().keyPem = *key;
  return okStatus();
}

bool tlsServing() {
  std::lock_guard<std::mutex> lock(tls().mutex);
  return !tls().certPem.empty();
}

bool tlsCalling() {
  std::lock_guard<std::mutex> lock(tls().mutex);
  return !tls().caPem.empty();
}

std::shared_ptr<grpc::ServerCredentials> listenCredentials() {
  std::lock_guard<std::mutex> lock(tls().mutex);
  if (tls().certPem.empty()) return grpc::InsecureServerCredentials();
  grpc::SslServerCredentialsOptions o;
  o.pem_key_cert_pairs.push_back({tls().keyPem, tls().certPem});
  return grpc::SslServerCredentials(o);
}

bool isLoopback(const std::string& hostPort) {
  std::string host = hostPort.substr(0, hostPort.rfind(':'));
  if (host.size() >= 2 && host.front() == '[' && host.back() == ']') host = host.substr(1, host.size() - 2);
  return host == "localhost" || host == "::1" || host.rfind("127.", 0) == 0;
}

Status requireTlsBeyondLoopback(const std::string& hostPort, const std::string& option) {
  if (isLoopback(hostPort) || tlsServing()) return okStatus();
  return invalidArgument(option + " " + hostPort +
                         " is not a loopback address: serving beyond this machine needs TLS (--tls-cert and "
                         "--tls-key; brickray cluster up --tls makes a CA and certificates)");
}

std::shared_ptr<grpc::Channel> makeChannel(const std::string& address) {
  grpc::ChannelArguments args;
  args.SetInt(GRPC_ARG_ENABLE_HTTP_PROXY, 0);
  args.SetMaxReceiveMessageSize(kMaxMessageBytes);
  args.SetMaxSendMessageSize(kMaxMessageBytes);
  std::string ca;
  {
    std::lock_guard<std::mutex> lock(tls().mutex);
    ca = tls().caPem;
  }
  if (ca.empty() || address.rfind("unix:", 0) == 0)
    return grpc::CreateCustomChannel(address, grpc::InsecureChannelCredentials(), args);
  grpc::SslCredentialsOptions o;
  o.pem_root_certs = ca;
  return grpc::CreateCustomChannel(address, grpc::SslCredentials(o), args);
}

void addCredentials(grpc::ClientContext& ctx, const std::string& secret) {
  if (!secret.empty()) ctx.AddMetadata("authorization", "Bearer " + secret);
}

bool hasCredentials(const grpc::ServerContext& ctx, const std::string& secret) {
  if (secret.empty()) return true;
  const auto& md = ctx.client_metadata();
  const std::string want = "Bearer " + secret;
  for (auto it = md.find("authorization"); it != md.end() && it->first == "authorization"; ++it) {
    const grpc::string_ref& got = it->second;
    if (got.size() != want.size()) continue;
    unsigned diff = 0;
    for (size_t i = 0; i < want.size(); ++i) diff |= unsigned(uint8_t(got.data()[i]) ^ uint8_t(want[i]));
    if (diff == 0) return true;
  }
  return false;
}

Result<std::unique_ptr<grpc::Server>> startHealthServer(const std::string& listen, int& port) {
  if (listen.empty()) return std::unique_ptr<grpc::Server>();
  grpc::EnableDefaultHealthCheckService(true);
  grpc::ServerBuilder builder;
  builder.AddListeningPort(listen, grpc::InsecureServerCredentials(), &port);
  configureServer(builder);
  std::unique_ptr<grpc::Server> server = builder.BuildAndStart();
  if (!server || port == 0) return unavailable(listenFailure(listen) + " (--health-listen)");
  server->GetHealthCheckService()->SetServingStatus(true);
  return server;
}

grpc::Status toGrpc(const Error& e) { return grpc::Status(grpc::StatusCode(int(e.code)), e.message); }

Error fromGrpc(const grpc::Status& s, const std::string& context) {
  std::string msg = s.error_message();
  if (s.error_code() == grpc::StatusCode::UNAVAILABLE || s.error_code() == grpc::StatusCode::DEADLINE_EXCEEDED)
    msg = "unreachable (" + msg + ")";
  return Error{ErrorCode(int(s.error_code())), context + ": " + msg};
}

}  // namespace brickray
