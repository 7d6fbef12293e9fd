#include "proto/grpc_util.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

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

std::shared_ptr<grpc::Channel> makeChannel(const std::string& address) {
  grpc::ChannelArguments args;
  args.SetInt(GRPC_ARG_ENABLE_HTTP_PROXY, 0);
  args.SetMaxReceiveMessageSize(kMaxMessageBytes);
  args.SetMaxSendMessageSize(kMaxMessageBytes);
  return grpc::CreateCustomChannel(address, grpc::InsecureChannelCredentials(), args);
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

grpc::Status toGrpc(const Error& e) { return grpc::Status(grpc::StatusCode(int(e.code)), e.message); }

Error fromGrpc(const grpc::Status& s, const std::string& context) {
  std::string msg = s.error_message();
  if (s.error_code() == grpc::StatusCode::UNAVAILABLE || s.error_code() == grpc::StatusCode::DEADLINE_EXCEEDED)
    msg = "unreachable (" + msg + ")";
  return Error{ErrorCode(int(s.error_code())), context + ": " + msg};
}

}  // namespace brickray
