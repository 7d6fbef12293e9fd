// gRPC helpers shared by every RPC adapter: channels that never go through a proxy, and the
// mapping between brickray's Error (codes aligned with gRPC's) and grpc::Status.
#pragma once

#include <grpcpp/grpcpp.h>

#include <memory>
#include <string>

#include "common/error.h"
#include "common/secret_file.h"

namespace brickray {

constexpr int kMaxMessageBytes = 64 << 20;

// A channel to "unix:/path" or "host:port": HTTP proxies disabled (a proxy variable in the
// environment must not reroute loopback traffic), messages up to kMaxMessageBytes; TCP
// channels use TLS once useTlsCa() has been called.
std::shared_ptr<grpc::Channel> makeChannel(const std::string& address);

// Transport security, one configuration per process (its options name the files once, at
// start-up, before any channel or server is made).
// Clients (TCP channels) verify servers against this CA certificate (PEM file); errors name
// `option` and the file.
Status useTlsCa(const std::string& caFile, const std::string& option = "--tls-ca");
// Servers present this certificate chain and private key (PEM files) on their TCP ports.
Status useTlsServerCertificate(const std::string& certFile, const std::string& keyFile);
bool tlsServing();
bool tlsCalling();  // a CA is set: TCP channels use TLS
// The credentials of a TCP listening port: TLS when a server certificate is set, else plain.
std::shared_ptr<grpc::ServerCredentials> listenCredentials();
// Whether a listening host:port is on loopback (127.0.0.0/8, ::1, localhost), where plain TCP is
// allowed; other addresses need TLS (and authentication).
bool isLoopback(const std::string& hostPort);
// The error of a server asked to listen beyond loopback without TLS, or OK.
Status requireTlsBeyondLoopback(const std::string& hostPort, const std::string& option);

// A server's listening options: no SO_REUSEPORT (gRPC's default would let a second server bind
// the same port silently and take calls), message sizes up to kMaxMessageBytes.
void configureServer(grpc::ServerBuilder& builder);
// Why a server could not listen on `address` ("host:port"): a plain bind's error, e.g.
// "127.0.0.1:4000 is taken (Address already in use): is another server listening there?".
std::string listenFailure(const std::string& address);

// Bearer credentials: a cluster secret (workers to the master) or a client token (clients to the
// master), sent as the call's "authorization" metadata. Empty: none sent / none required.
void addCredentials(grpc::ClientContext& ctx, const std::string& secret);
// Whether the call carries `secret` (compared in constant time); true when `secret` is empty.
bool hasCredentials(const grpc::ServerContext& ctx, const std::string& secret);

// A plain-TCP server with only the standard health service (grpc.health.v1), for probes that
// cannot speak TLS (Kubernetes' grpc probes): it reveals nothing but SERVING. `port` gets the
// bound port. An empty `listen` (the option not given) starts nothing: a null server.
Result<std::unique_ptr<grpc::Server>> startHealthServer(const std::string& listen, int& port);

grpc::Status toGrpc(const Error& e);
// The status as an Error, its message prefixed with `context` ("DataServer at unix:/…: …").
Error fromGrpc(const grpc::Status& s, const std::string& context);

}  // namespace brickray
