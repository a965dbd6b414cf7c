// Checks shared by the libFuzzer targets: a broken property aborts, which libFuzzer reports.
#pragma once

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <string_view>

namespace moebius::fuzz {

/// Prints why the input is a bug and aborts (libFuzzer saves the input as a crash).
[[noreturn]] inline void fail(const std::string& why) {
  std::fprintf(stderr, "fuzz property broken: %s\n", why.c_str());
  std::abort();
}

/// A parse error must read "NAME:LINE: what" with LINE a line of `text` (1-based).
inline void checkParseErrorMessage(std::string_view message, const std::string& name,
                                   std::string_view text) {
  const std::string prefix = name + ":";
  if (message.substr(0, prefix.size()) != prefix) fail("no file name in: " + std::string(message));
  size_t position = prefix.size();
  long long line = 0;
  while (position < message.size() && message[position] >= '0' && message[position] <= '9' &&
         line < 1000000000000LL) {
    line = line * 10 + (message[position] - '0');
    ++position;
  }
  if (message.substr(position, 2) != ": ") fail("no line number in: " + std::string(message));
  const long long lines = 1 + std::count(text.begin(), text.end(), '\n');
  if (line < 1 || line > lines) {
    fail("line " + std::to_string(line) + " of " + std::to_string(lines) +
         " in: " + std::string(message));
  }
}

}  // namespace moebius::fuzz
