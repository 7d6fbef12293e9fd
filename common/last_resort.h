// The last resort of every program's main: an exception that escaped (an allocation that failed
// despite the limits checked up front, or a bug) ends the program with a message and exit
// status 1 instead of std::terminate's abort. Errors are Results everywhere else; this is not
// how they are reported.
#pragma once

#include <cstdio>
#include <exception>
#include <new>

namespace brickray {

template <class Fn>
int guardedMain(const char* program, Fn&& body) noexcept {
  try {
    return body();
  } catch (const std::bad_alloc&) {
    std::fprintf(stderr, "%s: error: out of memory (an allocation failed; lower the image size, the cache or the "
                 "threads, or raise `ulimit -v`)\n", program);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "%s: internal error: %s\n", program, e.what());
  } catch (...) {
    std::fprintf(stderr, "%s: internal error: an unknown exception\n", program);
  }
  return 1;
}

}  // namespace brickray
