// Error and Result: how every library API in brickray reports failure.
// Codes follow gRPC's status codes so the RPC adapters can map them one to one.
#pragma once

#include <cassert>
#include <string>
#include <utility>
#include <variant>

namespace brickray {

enum class ErrorCode : int {
  kOk = 0,
  kCancelled = 1,
  kUnknown = 2,
  kInvalidArgument = 3,
  kDeadlineExceeded = 4,
  kNotFound = 5,
  kAlreadyExists = 6,
  kPermissionDenied = 7,
  kResourceExhausted = 8,
  kFailedPrecondition = 9,
  kAborted = 10,
  kOutOfRange = 11,
  kUnimplemented = 12,
  kInternal = 13,
  kUnavailable = 14,
  kDataLoss = 15,
  kUnauthenticated = 16,
};

const char* errorCodeName(ErrorCode code);

struct Error {
  ErrorCode code = ErrorCode::kUnknown;
  std::string message;

  // "INVALID_ARGUMENT: message"
  std::string toString() const;
};

inline Error invalidArgument(std::string msg) { return {ErrorCode::kInvalidArgument, std::move(msg)}; }
inline Error notFound(std::string msg) { return {ErrorCode::kNotFound, std::move(msg)}; }
inline Error dataLoss(std::string msg) { return {ErrorCode::kDataLoss, std::move(msg)}; }
inline Error outOfRange(std::string msg) { return {ErrorCode::kOutOfRange, std::move(msg)}; }
inline Error unimplemented(std::string msg) { return {ErrorCode::kUnimplemented, std::move(msg)}; }
inline Error internalError(std::string msg) { return {ErrorCode::kInternal, std::move(msg)}; }
inline Error unavailable(std::string msg) { return {ErrorCode::kUnavailable, std::move(msg)}; }
inline Error resourceExhausted(std::string msg) { return {ErrorCode::kResourceExhausted, std::move(msg)}; }
inline Error failedPrecondition(std::string msg) { return {ErrorCode::kFailedPrecondition, std::move(msg)}; }

struct Unit {};

// A value or an Error. Accessing value() of an error result is a programming error.
template <class T>
class [[nodiscard]] Result {
 public:
  Result(T value) : v_(std::in_place_index<0>, std::move(value)) {}
  Result(Error error) : v_(std::in_place_index<1>, std::move(error)) {}

  bool ok() const { return v_.index() == 0; }
  explicit operator bool() const { return ok(); }

  T& value() & { assert(ok()); return std::get<0>(v_); }
  const T& value() const& { assert(ok()); return std::get<0>(v_); }
  T&& value() && { assert(ok()); return std::get<0>(std::move(v_)); }
  const Error& error() const { assert(!ok()); return std::get<1>(v_); }

  T* operator->() { return &value(); }
  const T* operator->() const { return &value(); }
  T& operator*() & { return value(); }
  const T& operator*() const& { return value(); }

 private:
  std::variant<T, Error> v_;
};

using Status = Result<Unit>;
inline Status okStatus() { return Unit{}; }

}  // namespace brickray
