// The master's browser gateway (brickray-master --http HOST:PORT): serves the single-page viewer
// (master/web/, compiled into the binary), a WebSocket per session, the datasets and their
// histograms as JSON, and /metrics. A thin adapter over SessionCore, as the gRPC service is:
// nothing of gRPC here.
//
// Authentication is the client port's: with a client token, every data path (/api/…, the
// session socket, /metrics) needs it, as ?token=… (a browser cannot set headers on a
// WebSocket) or "Authorization: Bearer …". The static files are the same for everyone and hold
// no data; they are served to anyone.
//
// Session protocol (JSON text from the browser, one object per message):
//   {"scene": PATCH, "dataset": NAME?}   a merge patch of the scene (the whole scene first)
//   {"view": {"eye": [x,y,z], "lookAt": …, "up": …, "fovy": f, "height": h, "timestep": t}}
//   {"quality": {"encoding": "png" | "jpeg", "jpegQuality": 1…100}}
//   {"frame": ID}                        a frame of the scene as it is now
// and from the master: text {"ack": VERSION, "dataset": NAME} or {"error": MESSAGE, "code":
// NAME, "request": ID?}, and each frame as one binary message: a 4-byte little-endian length,
// that many bytes of JSON (request, version, sequence, encoding, width, height, refining,
// superseded, dropped, stats), then the PNG or JPEG bytes.
#pragma once

#include <functional>
#include <memory>
#include <string>

#include "common/error.h"
#include "master/frame_budget.h"
#include "master/master_core.h"
#include "master/session_core.h"

namespace brickray::master {

struct WebGatewayOptions {
  std::string listen;           // host:port; port 0: ephemeral
  std::string token;            // the client token; empty: none asked
  std::function<std::string()> metrics;  // the master's /metrics text
};

class WebGateway {
 public:
  virtual ~WebGateway() = default;
  virtual int port() const = 0;
  virtual void stop() = 0;  // ends every session; returns when their threads are done
};

// `sessionOptions`, `registry`, `core` and `budget` are the master's and outlive the gateway.
Result<std::unique_ptr<WebGateway>> startWebGateway(const WebGatewayOptions& options, MasterCore& core,
                                                     FrameBudget& budget, const SessionOptions& sessionOptions,
                                                     SessionRegistry& registry);

// The viewer's files (master/web/), compiled in: content and MIME type by path ("/viewer.js").
struct WebAsset {
  const char* path;
  const char* contentType;
  const unsigned char* data;
  unsigned long size;
};
const WebAsset* findWebAsset(const std::string& path);

}  // namespace brickray::master
