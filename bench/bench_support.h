// Small helpers shared by the benchmark programs: option lists, /proc readings, statistics,
// pipe writes, number formatting and the 3D systems' names.
#pragma once

#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "moebius/deform.h"

namespace moebius_bench {

/// "CV", "ED" or "auto", as the benchmarks' labels and headers name a 3D system.
inline const char* systemName(moebius::SpaceSystem system) {
  switch (system) {
    case moebius::SpaceSystem::CornerVariables:
      return "CV";
    case moebius::SpaceSystem::EdgeDeviation:
      return "ED";
    case moebius::SpaceSystem::Auto:
      return "auto";
  }
  return "?";
}

/// The non-empty items of a comma-separated list.
inline std::vector<std::string> splitList(const std::string& text) {
  std::vector<std::string> items;
  std::stringstream in(text);
  std::string item;
  while (std::getline(in, item, ',')) {
    if (!item.empty()) items.push_back(item);
  }
  return items;
}

/// Value in KiB of a "Key:   123 kB" line of /proc/self/status, 0 when absent.
inline long procStatusKiB(const char* key) {
  std::ifstream status("/proc/self/status");
  std::string line;
  const size_t length = std::strlen(key);
  while (std::getline(status, line)) {
    if (line.compare(0, length, key) == 0 && line.size() > length && line[length] == ':') {
      return std::atol(line.c_str() + length + 1);
    }
  }
  return 0;
}

/// Median, 0 for no values.
inline double median(std::vector<double> values) {
  if (values.empty()) return 0.0;
  std::sort(values.begin(), values.end());
  const size_t n = values.size();
  return n % 2 ? values[n / 2] : 0.5 * (values[n / 2 - 1] + values[n / 2]);
}

/// Writes all of data to fd (a pipe to the parent), giving up on an error.
inline void writeAll(int fd, const void* data, size_t size) {
  const char* bytes = static_cast<const char*>(data);
  while (size > 0) {
    const ssize_t written = write(fd, bytes, size);
    if (written <= 0) return;
    bytes += written;
    size -= static_cast<size_t>(written);
  }
}

/// printf-style formatting of one number.
inline std::string fixed(const char* pattern, double value) {
  char buffer[64];
  std::snprintf(buffer, sizeof buffer, pattern, value);
  return buffer;
}

/// The "model name" of the first CPU in /proc/cpuinfo.
inline std::string cpuModel() {
  std::ifstream cpuinfo("/proc/cpuinfo");
  std::string line;
  while (std::getline(cpuinfo, line)) {
    if (line.rfind("model name", 0) == 0) {
      const size_t colon = line.find(':');
      return colon == std::string::npos ? line : line.substr(colon + 2);
    }
  }
  return "unknown";
}

}  // namespace moebius_bench
