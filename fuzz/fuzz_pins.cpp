// libFuzzer target: parsePins on any bytes.
// Properties: only ParseError (naming the file and an existing line) escapes; a parsed pin has
// a non-negative vertex, a finite target and a positive weight (infinite for a hard pin).
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "fuzz_support.h"
#include "moebius/io.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  const std::string name = "fuzz.csv";
  std::vector<moebius::Pin> pins;
  try {
    pins = moebius::parsePins(text, name);
  } catch (const moebius::ParseError& error) {
    moebius::fuzz::checkParseErrorMessage(error.what(), name, text);
    return 0;
  }
  for (const moebius::Pin& pin : pins) {
    if (pin.vertex < 0) moebius::fuzz::fail("negative pin vertex");
    if (!pin.target.allFinite()) moebius::fuzz::fail("non-finite pin target");
    if (!(pin.weight > 0.0) || std::isnan(pin.weight)) moebius::fuzz::fail("bad pin weight");
  }
  return 0;
}
