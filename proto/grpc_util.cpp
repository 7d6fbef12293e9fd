#include "proto/grpc_util.h"

namespace brickray {

std::shared_ptr<grpc::Channel> makeChannel(const std::string& address) {
  grpc::ChannelArguments args;
  args.SetInt(GRPC_ARG_ENABLE_HTTP_PROXY, 0);
  args.SetMaxReceiveMessageSize(kMaxMessageBytes);
  args.SetMaxSendMessageSize(kMaxMessageBytes);
  return grpc::CreateCustomChannel(address, grpc::InsecureChannelCredentials(), args);
}

grpc::Status toGrpc(const Error& e) { return grpc::Status(grpc::StatusCode(int(e.code)), e.message); }

Error fromGrpc(const grpc::Status& s, const std::string& context) {
  std::string msg = s.error_message();
  if (s.error_code() == grpc::StatusCode::UNAVAILABLE || s.error_code() == grpc::StatusCode::DEADLINE_EXCEEDED)
    msg = "unreachable (" + msg + ")";
  return Error{ErrorCode(int(s.error_code())), context + ": " + msg};
}

}  // namespace brickray
