// The `moebius` command: deform, project, interpolate and measure OBJ meshes from the shell.
//
// Exit status: 0 done, 2 bad input or arguments (nothing written), 3 the solver did not
// converge (nothing written but the --report). Every error is caught here, so no input crashes.
#include <algorithm>
#include <cctype>
#include <cerrno>
#include <chrono>
#include <climits>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <new>
#include <set>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "moebius/deform.h"
#include "moebius/interpolate.h"
#include "moebius/io.h"
#include "moebius/measures.h"
#include "moebius/mesh.h"
#include "moebius/types.h"

namespace {

using moebius::Index;

constexpr const char* kVersion = "0.1.0";

constexpr int kExitSuccess = 0;
constexpr int kExitBadInput = 2;
constexpr int kExitNotConverged = 3;

/// The weight of the pull towards the shape in `moebius project`: the library's default.
constexpr double kDefaultProjectionWeight = 1.0;

/// A malformed command line: reported with a hint to --help.
class UsageError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

std::string format(const char* pattern, double value) {
  char buffer[64];
  std::snprintf(buffer, sizeof buffer, pattern, value);
  return buffer;
}

std::string usage() {
  // The defaults shown are the library's, so the help cannot drift from the code.
  const moebius::DeformOptions defaults;
  const moebius::InterpolationOptions interpolationDefaults;
  return std::string("moebius ") + kVersion +
         " - deform and measure meshes with piecewise Möbius transformations\n"
         "\n"
         "usage:\n"
         "  moebius deform REST.obj PINS.csv -o OUT.obj [--mode amap|mc|iap] [--dim auto|2|3]\n"
         "          [--system auto|cv|ed] [--region-rings K] [--region FILE]\n"
         "          [--alpha-inv A] [--max-iters N] [--tolerance T] [--report REPORT.json]\n"
         "          [--path-end]\n"
         "  moebius project REST.obj SHAPE.obj -o OUT.obj [--mode amap|mc|iap] [--dim auto|2|3]\n"
         "          [--pins PINS.csv] [--weight W] [--system auto|cv|ed] [--alpha-inv A]\n"
         "          [--max-iters N] [--tolerance T] [--report REPORT.json]\n"
         "  moebius interpolate A.obj B.obj -o OUT.obj --t T[,T...] [--mc] [--dim auto|2|3]\n"
         "          [--max-iters N] [--tolerance T] [--report REPORT.json]  (T may be <0 or >1)\n"
         "  moebius measure REST.obj DEFORMED.obj [--json]\n"
         "  moebius --help | --version\n"
         "\n"
         "deform: moves the pinned vertices exactly to their targets (soft pins towards them)\n"
         "and the rest of the mesh by piecewise Möbius transformations. OUT.obj keeps the vertex\n"
         "order, the polygon faces and the texture coordinates of REST.obj.\n"
         "  -o OUT.obj          the deformed mesh to write\n"
         "  --mode MODE         amap: as-Möbius-as-possible (default); mc: exact metric-conformal\n"
         "                      (length cross-ratios kept); iap: exact intersection angles (2D)\n"
         "  --dim DIM           auto: planar meshes in the plane, others in space (default);\n"
         "                      2: planar solve (the mesh must be planar); 3: space solve\n"
         "  --system SYSTEM     unknowns of a space (3D) solve; planar solves ignore it.\n"
         "                      ed: a quaternion per vertex (fast on triangle meshes; larger\n"
         "                      faces keep their cross-ratios as constraints, less robust than\n"
         "                      cv for large pin moves); cv: a quaternion per face corner (any\n"
         "                      polygons); auto: ed for triangle meshes, cv otherwise (default)\n"
         "  --region-rings K    only vertices within K >= 0 edge rings of a pin move; the rest\n"
         "                      stay exactly where they are (default: the whole mesh moves)\n"
         "  --region FILE       only the vertices listed in FILE move (0-based indices separated\n"
         "                      by blanks or newlines, # starts a comment); with --region-rings\n"
         "                      too, a vertex moves when either allows it. A pin outside the\n"
         "                      region must keep its rest position\n"
         "  --path-end          mc, iap (and cv amap where the moving faces are triangles): end\n"
         "                      where the penalty path freezes the energy, not at the\n"
         "                      constrained minimiser (the default: the same result at any\n"
         "                      scale and from any start)\n"
         "  --alpha-inv A       inversion control, A >= 0 (default 0.1 planar, 0.5 space)\n"
         "  --max-iters N       iteration limit, N >= 1 (default " +
         std::to_string(defaults.maxIterations) +
         ")\n"
         "  --tolerance T       relative constraint tolerance, T > 0 (default " +
         format("%g", defaults.tolerance) +
         ")\n"
         "  --report FILE       write a JSON report: iterations, seconds, converged, energy,\n"
         "                      max_constraint_error, max_pin_error (hard pins),\n"
         "                      max_soft_pin_error and rms_soft_pin_error (soft pins, 0 without),\n"
         "                      dimension, system (null for 2D), region_rings and region (null\n"
         "                      when not given) and the per-iteration history.\n"
         "                      It is written even when the solver does not converge\n"
         "                      (with \"converged\": false), so pipelines can inspect the run.\n"
         "  PINS.csv holds one pin a line, 'index x y z [weight]': 0-based vertex index in OBJ\n"
         "  order, target position and an optional weight: a positive number makes the pin\n"
         "  soft (a pull of that weight times the vertex's share of the mesh area, so it means\n"
         "  the same on any mesh size), 'hard' or none keeps it exact. Blank lines and lines\n"
         "  starting with # are skipped.\n"
         "\n"
         "project: the piecewise-Möbius deformation of REST.obj nearest to SHAPE.obj (same\n"
         "vertices and faces), e.g. a sculpted or posed copy: the solve starts from SHAPE and\n"
         "pulls every vertex towards its SHAPE position with the weight W; a Möbius image of\n"
         "REST comes back unchanged. OUT.obj keeps the vertex order, faces and texture\n"
         "coordinates of REST.obj.\n"
         "  -o OUT.obj          the projected mesh to write\n"
         "  --mode MODE         amap (default), mc (exactly metric-conformal) or iap (2D)\n"
         "  --dim DIM           auto (default), 2 or 3, as for deform\n"
         "  --pins PINS.csv     vertices pinned on top, hard or soft as in the file for deform;\n"
         "                      they replace the pull towards SHAPE at their vertices\n"
         "  --weight W          pull of every other vertex towards SHAPE, W > 0 (default " +
         format("%g", kDefaultProjectionWeight) +
         ");\n"
         "                      larger stays closer to SHAPE, smaller is smoother\n"
         "  --system SYSTEM     as for deform\n"
         "  --alpha-inv A       inversion control, A >= 0 (default 0: a Möbius image of REST\n"
         "                      is its own projection)\n"
         "  --max-iters N, --tolerance T   as for deform\n"
         "  --report FILE       the deform report's fields (max_soft_pin_error and\n"
         "                      rms_soft_pin_error: the distance of the result to SHAPE and of\n"
         "                      the soft pins to their targets) and shape, weight and pins\n"
         "                      (null without --pins); written even when not converged.\n"
         "\n"
         "interpolate: the shape at time T between A.obj (T = 0) and B.obj (T = 1), which must\n"
         "have the same vertices and faces, with bounded conformal distortion; T < 0 and T > 1\n"
         "extrapolate. OUT.obj keeps the vertex order, the polygon faces and the texture\n"
         "coordinates of A.obj.\n"
         "  -o OUT.obj          the interpolated mesh to write; with several T it must hold {t}\n"
         "                      (replaced by T, as in out_{t}.obj) or {i} (the 0-based position\n"
         "                      of T in the list)\n"
         "  --t T[,T...]        the time, or a comma-separated list of times sharing one\n"
         "                      extraction (--t 0,0.25,0.5 -o out_{i}.obj)\n"
         "  --mc                exact metric-conformal: the length cross-ratios blend\n"
         "                      geometrically, lcr_T / lcr_A = (lcr_B / lcr_A)^T\n"
         "  --dim DIM           auto: planar when both shapes lie in the plane of A (default);\n"
         "                      2: planar; 3: space\n"
         "  --max-iters N       iteration limit of each solve, N >= 1 (default " +
         std::to_string(interpolationDefaults.maxIterations) +
         ")\n"
         "  --tolerance T       relative constraint tolerance, T > 0 (default " +
         format("%g", interpolationDefaults.tolerance) +
         ")\n"
         "  --report FILE       write a JSON report: t, iterations, seconds, converged, energy,\n"
         "                      max_constraint_error (over all T), max_pin_error (null: no\n"
         "                      pins), dimension, mc, the extraction's seconds and iterations\n"
         "                      and one entry per T under \"samples\"; written even when a\n"
         "                      solve does not converge.\n"
         "\n"
         "measure: conformal distortion of DEFORMED.obj against REST.obj (same vertices and\n"
         "faces): quasiconformal, metric-conformal and intersection-angle errors, concyclicity,\n"
         "polygon cross-ratio change and flipped faces; --json prints them as one JSON object.\n"
         "\n"
         "exit status:\n"
         "  0  done\n"
         "  2  bad input or arguments; the message names the file, line or element, and no\n"
         "     output file is written\n"
         "  3  the solver did not converge; OUT.obj is not written (the --report is); with\n"
         "     several T none is written\n";
}

// ---------------------------------------------------------------------------------------------
// Command-line parsing.

/// Options and positional arguments of one command; options given twice keep the last value.
struct CommandLine {
  std::vector<std::string> positionals;
  std::map<std::string, std::string> values;
  std::set<std::string> flags;
  bool help = false;

  const std::string* value(const std::string& option) const {
    const auto found = values.find(option);
    return found == values.end() ? nullptr : &found->second;
  }
  bool flag(const std::string& option) const { return flags.count(option) != 0; }
};

CommandLine parseCommandLine(const std::string& command, const std::vector<std::string>& args,
                             const std::set<std::string>& valueOptions,
                             const std::set<std::string>& flagOptions) {
  CommandLine line;
  bool onlyPositionals = false;
  for (std::size_t a = 0; a < args.size(); ++a) {
    const std::string& arg = args[a];
    if (onlyPositionals || arg.size() < 2 || arg[0] != '-') {
      line.positionals.push_back(arg);
      continue;
    }
    if (arg == "--") {
      onlyPositionals = true;
      continue;
    }
    if (arg == "-h" || arg == "--help") {
      line.help = true;
      continue;
    }
    // Long options also accept the --name=value spelling.
    const std::size_t equals = arg.find('=');
    const bool hasInlineValue = arg.compare(0, 2, "--") == 0 && equals != std::string::npos;
    const std::string name = hasInlineValue ? arg.substr(0, equals) : arg;
    if (valueOptions.count(name) != 0) {
      if (hasInlineValue) {
        line.values[name] = arg.substr(equals + 1);
      } else if (a + 1 < args.size()) {
        // The next argument is the value even when it starts with '-' ("--t -0.5").
        line.values[name] = args[++a];
      } else {
        throw UsageError("option " + name + " needs a value");
      }
    } else if (flagOptions.count(name) != 0) {
      if (hasInlineValue) throw UsageError("option " + name + " takes no value");
      line.flags.insert(name);
    } else {
      throw UsageError("unknown option '" + arg + "' for '" + command + "'");
    }
  }
  return line;
}

void requirePositionals(const std::string& command, const CommandLine& line, std::size_t count,
                        const std::string& what) {
  if (line.positionals.size() < count) {
    throw UsageError(command + " needs " + what);
  }
  if (line.positionals.size() > count) {
    throw UsageError(command + " takes " + what + ", but '" + line.positionals[count] +
                     "' is one argument too many");
  }
}

const std::string& requireValue(const std::string& command, const CommandLine& line,
                                const std::string& option, const std::string& what) {
  const std::string* value = line.value(option);
  if (value == nullptr) throw UsageError(command + " needs " + option + " " + what);
  return *value;
}

double parseFiniteNumber(const std::string& option, const std::string& text) {
  const char* begin = text.c_str();
  char* end = nullptr;
  // strtod would skip leading blanks and accept "nan" or "inf"; neither is a valid number here.
  const bool blankStart = text.empty() || std::isspace(static_cast<unsigned char>(text[0]));
  const double value = blankStart ? NAN : std::strtod(begin, &end);
  if (blankStart || end != begin + text.size() || !std::isfinite(value)) {
    throw UsageError(option + " needs a finite number, got '" + text + "'");
  }
  return value;
}

/// A whole number from `minimum` to INT_MAX, digits only (no sign, blanks or exponent).
int parseInteger(const std::string& option, const std::string& text, int minimum) {
  const char* begin = text.c_str();
  char* end = nullptr;
  errno = 0;
  const bool digitStart = !text.empty() && std::isdigit(static_cast<unsigned char>(text[0]));
  const long long value = digitStart ? std::strtoll(begin, &end, 10) : 0;
  if (!digitStart || end != begin + text.size() || errno == ERANGE || value < minimum ||
      value > INT_MAX) {
    throw UsageError(option + " needs a whole number from " + std::to_string(minimum) + " to " +
                     std::to_string(INT_MAX) + ", got '" + text + "'");
  }
  return static_cast<int>(value);
}

// ---------------------------------------------------------------------------------------------
// Input and output.

void requireInputFile(const std::string& path) {
  std::error_code error;
  const auto status = std::filesystem::status(path, error);
  if (!std::filesystem::exists(status)) throw moebius::ParseError(path + ": no such file");
  if (std::filesystem::is_directory(status)) {
    throw moebius::ParseError(path + ": is a directory, not a file");
  }
}

/// Fails before any work when the file could not be created later (its directory is missing).
void requireOutputDirectory(const std::string& path) {
  const std::filesystem::path parent = std::filesystem::path(path).parent_path();
  std::error_code error;
  if (!parent.empty() && !std::filesystem::is_directory(parent, error)) {
    throw moebius::Error(path + ": cannot write the file, directory '" + parent.string() +
                         "' does not exist");
  }
}

/// The token in quotes for an error message, with unprintable bytes escaped and long tokens cut.
std::string quotedToken(const std::string& token) {
  constexpr std::size_t kMaxShownBytes = 40;
  std::string quoted = "'";
  for (std::size_t i = 0; i < token.size() && i < kMaxShownBytes; ++i) {
    const auto byte = static_cast<unsigned char>(token[i]);
    if (byte >= 0x20 && byte < 0x7f) {
      quoted += static_cast<char>(byte);
    } else {
      char escaped[8];
      std::snprintf(escaped, sizeof escaped, "\\x%02x", byte);
      quoted += escaped;
    }
  }
  if (token.size() > kMaxShownBytes) quoted += "...";
  return quoted + "'";
}

/// A vertex index of a --region file and the line it was read from (1-based).
struct RegionEntry {
  Index vertex = 0;
  long long line = 0;
};

/// One 0-based vertex index: digits only, so "-1", "2.0" and "1,2" are rejected.
Index parseRegionIndex(const std::string& token, const std::string& path, long long line) {
  const bool digitsOnly = std::all_of(token.begin(), token.end(), [](char c) {
    return std::isdigit(static_cast<unsigned char>(c)) != 0;
  });
  errno = 0;
  const long long value = digitsOnly ? std::strtoll(token.c_str(), nullptr, 10) : -1;
  if (!digitsOnly || errno == ERANGE) {
    throw moebius::ParseError(path + ":" + std::to_string(line) +
                              ": expected a vertex index (a whole number >= 0), found " +
                              quotedToken(token) + "; separate indices by blanks or newlines");
  }
  return static_cast<Index>(value);
}

/// Reads a --region file: 0-based vertex indices separated by blanks or newlines, '#' starting
/// a comment to the end of its line. Throws ParseError "FILE:LINE: what is wrong".
std::vector<RegionEntry> readRegion(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    throw moebius::ParseError(path + ": cannot open file (" + std::strerror(errno) + ")");
  }
  constexpr const char* kByteOrderMark = "\xEF\xBB\xBF";
  const auto isBlank = [](char c) { return std::isspace(static_cast<unsigned char>(c)) != 0; };
  std::vector<RegionEntry> entries;
  std::string text;
  long long line = 0;
  while (std::getline(in, text)) {
    ++line;
    if (line == 1 && text.compare(0, 3, kByteOrderMark) == 0) text.erase(0, 3);
    const std::size_t comment = text.find('#');
    if (comment != std::string::npos) text.erase(comment);
    std::size_t position = 0;
    while (position < text.size()) {
      while (position < text.size() && isBlank(text[position])) ++position;
      std::size_t end = position;
      while (end < text.size() && !isBlank(text[end])) ++end;
      if (end > position) {
        entries.push_back(
            {parseRegionIndex(text.substr(position, end - position), path, line), line});
      }
      position = end;
    }
  }
  if (in.bad()) {
    throw moebius::ParseError(path + ": cannot read file (" + std::strerror(errno) + ")");
  }
  return entries;
}

/// The vertices of a --region file, each checked against the mesh (the error names its line).
std::vector<Index> regionVertices(const std::vector<RegionEntry>& entries, const std::string& path,
                                  const moebius::PolygonMesh& mesh, bool withRings) {
  if (entries.empty() && !withRings) {
    throw moebius::ParseError(path +
                              ": lists no vertex index, so nothing could move; give at least one "
                              "index or leave out --region");
  }
  std::vector<Index> vertices;
  vertices.reserve(entries.size());
  for (const RegionEntry& entry : entries) {
    if (entry.vertex >= mesh.numVertices()) {
      throw moebius::ParseError(path + ":" + std::to_string(entry.line) + ": vertex " +
                                std::to_string(entry.vertex) + " is out of range (the mesh has " +
                                std::to_string(mesh.numVertices()) + " vertices)");
    }
    vertices.push_back(entry.vertex);
  }
  return vertices;
}

/// Builds the mesh of an OBJ, naming the file in the library's message.
moebius::PolygonMesh buildMesh(const moebius::ObjMesh& obj, const std::string& path) {
  try {
    return moebius::PolygonMesh(obj.positions, obj.faces);
  } catch (const moebius::InvalidMeshError& error) {
    throw moebius::InvalidMeshError(path + ": " + error.what());
  }
}

/// A face the way the OBJ file spells it (1-based), or a note that there is none.
std::string describeFace(const moebius::PolygonList& faces, Index face) {
  if (face >= faces.size()) return "no such face";
  std::string text = "'f";
  for (Index corner = 0; corner < faces.degree(face); ++corner) {
    text += " " + std::to_string(faces.vertex(face, corner) + 1);
  }
  return text + "'";
}

/// Two shapes of one mesh: the same number of vertices and the same faces, in the same order.
void requireSameMesh(const moebius::ObjMesh& first, const std::string& firstPath,
                     const moebius::ObjMesh& second, const std::string& secondPath) {
  if (first.positions.rows() != second.positions.rows()) {
    throw moebius::InvalidMeshError(secondPath + ": has " +
                                    std::to_string(second.positions.rows()) + " vertices but " +
                                    firstPath + " has " + std::to_string(first.positions.rows()) +
                                    "; both shapes must have the same vertices in the same order");
  }
  const Index faceCount = std::max(first.faces.size(), second.faces.size());
  for (Index face = 0; face < faceCount; ++face) {
    const bool same = face < first.faces.size() && face < second.faces.size() &&
                      first.faces.degree(face) == second.faces.degree(face) &&
                      std::equal(first.faces.indices.begin() + first.faces.offsets[face],
                                 first.faces.indices.begin() + first.faces.offsets[face + 1],
                                 second.faces.indices.begin() + second.faces.offsets[face]);
    if (!same) {
      throw moebius::InvalidMeshError(
          secondPath + ": face " + std::to_string(face) + " differs from " + firstPath + " (" +
          firstPath + ": " + describeFace(first.faces, face) + ", " + secondPath + ": " +
          describeFace(second.faces, face) + "); both shapes must have the same faces");
    }
  }
}

/// Writes `text` to a temporary file beside `path` and renames it, so no partial file remains.
void writeFileAtomically(const std::string& path, const std::string& text) {
  const std::string temporary =
      path + ".tmp-" + std::to_string(std::chrono::steady_clock::now().time_since_epoch().count());
  {
    std::ofstream out(temporary, std::ios::binary | std::ios::trunc);
    if (out) out << text;
    if (out) out.flush();
    if (!out) {
      const std::string reason = std::strerror(errno);
      std::remove(temporary.c_str());
      throw moebius::Error(path + ": cannot write the file (" + reason + ")");
    }
  }
  std::error_code error;
  std::filesystem::rename(temporary, path, error);
  if (error) {
    std::remove(temporary.c_str());
    throw moebius::Error(path + ": cannot write the file (" + error.message() + ")");
  }
}

// ---------------------------------------------------------------------------------------------
// JSON output (hand-written: the tool has no dependencies beyond the library).

std::string jsonNumber(double value) {
  return std::isfinite(value) ? format("%.17g", value) : "null";
}

std::string jsonString(const std::string& text) {
  std::string quoted = "\"";
  for (const char c : text) {
    if (c == '"' || c == '\\') {
      quoted += '\\';
      quoted += c;
    } else if (static_cast<unsigned char>(c) < 0x20) {
      char escape[8];
      std::snprintf(escape, sizeof escape, "\\u%04x", static_cast<unsigned>(c));
      quoted += escape;
    } else {
      quoted += c;
    }
  }
  return quoted + "\"";
}

/// One JSON object; members keep their insertion order and are rendered when added.
class JsonObject {
 public:
  JsonObject& number(const std::string& key, double value) { return raw(key, jsonNumber(value)); }
  JsonObject& integer(const std::string& key, long long value) {
    return raw(key, std::to_string(value));
  }
  JsonObject& boolean(const std::string& key, bool value) {
    return raw(key, value ? "true" : "false");
  }
  JsonObject& string(const std::string& key, const std::string& value) {
    return raw(key, jsonString(value));
  }
  JsonObject& raw(const std::string& key, std::string json) {
    members_.emplace_back(key, std::move(json));
    return *this;
  }

  /// One member a line for the top level; nested objects stay on one line.
  std::string render(bool multiline) const {
    const std::string open = multiline ? "{\n  " : "{";
    const std::string separator = multiline ? ",\n  " : ", ";
    std::string json = open;
    for (std::size_t m = 0; m < members_.size(); ++m) {
      if (m > 0) json += separator;
      json += jsonString(members_[m].first) + ": " + members_[m].second;
    }
    return json + (multiline ? "\n}\n" : "}");
  }

 private:
  std::vector<std::pair<std::string, std::string>> members_;
};

// ---------------------------------------------------------------------------------------------
// deform

const char* modeName(moebius::DeformMode mode) {
  switch (mode) {
    case moebius::DeformMode::Amap:
      return "amap";
    case moebius::DeformMode::MetricConformal:
      return "mc";
    case moebius::DeformMode::IntersectionAngle:
      return "iap";
  }
  return "unknown";
}

moebius::DeformMode parseMode(const std::string& text) {
  if (text == "amap") return moebius::DeformMode::Amap;
  if (text == "mc") return moebius::DeformMode::MetricConformal;
  if (text == "iap") return moebius::DeformMode::IntersectionAngle;
  throw UsageError("--mode must be amap, mc or iap, got '" + text + "'");
}

moebius::Dimension parseDimension(const std::string& text) {
  if (text == "auto") return moebius::Dimension::Auto;
  if (text == "2") return moebius::Dimension::Planar;
  if (text == "3") return moebius::Dimension::Space;
  throw UsageError("--dim must be auto, 2 or 3, got '" + text + "'");
}

moebius::SpaceSystem parseSystem(const std::string& text) {
  moebius::SpaceSystem system;
  if (moebius::parseSpaceSystem(text, system)) return system;
  throw UsageError("--system must be auto, cv or ed, got '" + text + "'");
}

/// "2D, amap" or "3D, mc, ED system": a space solve names the system it used.
std::string solveKind(const moebius::DeformResult& result, moebius::DeformMode mode) {
  std::string kind = result.dimension == moebius::Dimension::Space ? "3D, " : "2D, ";
  kind += modeName(mode);
  if (result.dimension == moebius::Dimension::Space) {
    std::string system = moebius::spaceSystemName(result.system);
    std::transform(system.begin(), system.end(), system.begin(),
                   [](unsigned char c) { return static_cast<char>(std::toupper(c)); });
    kind += ", " + system + " system";
  }
  return kind;
}

struct DeformRequest {
  std::string restPath, pinsPath, outputPath, reportPath, regionPath;
  moebius::DeformOptions options;
};

DeformRequest parseDeformRequest(const CommandLine& line) {
  requirePositionals("deform", line, 2, "REST.obj and PINS.csv");
  DeformRequest request;
  request.restPath = line.positionals[0];
  request.pinsPath = line.positionals[1];
  request.outputPath = requireValue("deform", line, "-o", "OUT.obj");
  if (const std::string* report = line.value("--report")) request.reportPath = *report;
  if (const std::string* mode = line.value("--mode")) request.options.mode = parseMode(*mode);
  if (const std::string* dim = line.value("--dim")) {
    request.options.dimension = parseDimension(*dim);
  }
  if (const std::string* system = line.value("--system")) {
    request.options.system = parseSystem(*system);
  }
  if (const std::string* rings = line.value("--region-rings")) {
    request.options.regionRings = parseInteger("--region-rings", *rings, 0);
  }
  if (const std::string* region = line.value("--region")) request.regionPath = *region;
  request.options.endAtConstrainedMinimiser = !line.flag("--path-end");
  if (const std::string* alpha = line.value("--alpha-inv")) {
    request.options.alphaInversion = parseFiniteNumber("--alpha-inv", *alpha);
    if (request.options.alphaInversion < 0.0) {
      throw UsageError("--alpha-inv must be >= 0, got '" + *alpha + "'");
    }
  }
  if (const std::string* iterations = line.value("--max-iters")) {
    request.options.maxIterations = parseInteger("--max-iters", *iterations, 1);
  }
  if (const std::string* tolerance = line.value("--tolerance")) {
    request.options.tolerance = parseFiniteNumber("--tolerance", *tolerance);
    if (request.options.tolerance <= 0.0) {
      throw UsageError("--tolerance must be > 0, got '" + *tolerance + "'");
    }
  }
  return request;
}

/// The per-iteration history of a solve as a JSON array.
std::string jsonHistory(const moebius::DeformResult& result) {
  std::string history = "[";
  for (std::size_t i = 0; i < result.history.size(); ++i) {
    const moebius::IterationReport& step = result.history[i];
    JsonObject entry;
    entry.integer("iteration", step.iteration)
        .number("energy", step.energy)
        .number("constraint_error", step.constraintLInf)
        .number("alpha", step.alpha)
        .number("eta", step.eta)
        .number("step", step.stepLInf)
        .boolean("kkt", step.kkt);
    history += (i == 0 ? "\n    " : ",\n    ") + entry.render(false);
  }
  history += result.history.empty() ? "]" : "\n  ]";
  return history;
}

long long countSoftPins(const std::vector<moebius::Pin>& pins) {
  return std::count_if(pins.begin(), pins.end(),
                       [](const moebius::Pin& pin) { return !pin.hard(); });
}

// The fields deform and project reports share: mesh size, pins and the solve's outcome.
void addSolveFields(JsonObject& report, const moebius::PolygonMesh& mesh,
                    const std::vector<moebius::Pin>& pins, const moebius::DeformResult& result,
                    const moebius::DeformOptions& options) {
  report.integer("vertices", mesh.numVertices())
      .integer("faces", mesh.numFaces())
      .integer("pin_count", static_cast<long long>(pins.size()))
      .integer("soft_pin_count", countSoftPins(pins))
      .boolean("converged", result.converged)
      .boolean("cancelled", result.cancelled)
      .integer("iterations", result.iterations)
      .number("seconds", result.seconds)
      .number("energy", result.energy)
      .number("max_constraint_error", result.maxConstraintError)
      .number("max_pin_error", result.maxPinError)
      .number("max_soft_pin_error", result.maxSoftPinError)
      .number("rms_soft_pin_error", result.rmsSoftPinError)
      .boolean("degenerate", result.degenerate)
      .raw("worst_edge", result.worstEdge[0] < 0
                             ? "null"
                             : "[" + std::to_string(result.worstEdge[0]) + ", " +
                                   std::to_string(result.worstEdge[1]) + "]")
      .raw("worst_face", result.worstFace < 0 ? "null" : std::to_string(result.worstFace))
      .raw("worst_error",
           result.worstEdge[0] < 0 && result.worstFace < 0 ? "null" : jsonNumber(result.worstError))
      .number("tolerance", options.tolerance)
      .integer("max_iterations", options.maxIterations);
}

std::string deformReport(const DeformRequest& request, const moebius::PolygonMesh& mesh,
                         const std::vector<moebius::Pin>& pins,
                         const moebius::DeformResult& result) {
  const moebius::DeformOptions& options = request.options;
  const bool space = result.dimension == moebius::Dimension::Space;
  JsonObject report;
  report.string("moebius_version", kVersion)
      .string("rest", request.restPath)
      .string("pins", request.pinsPath)
      .string("output", request.outputPath)
      .string("mode", modeName(options.mode))
      .string("dimension", space ? "3d" : "2d")
      // null: a planar solve has no system.
      .raw("system", space ? jsonString(moebius::spaceSystemName(result.system)) : "null")
      // null: the whole mesh may move.
      .raw("region_rings", options.regionRings < 0 ? "null" : std::to_string(options.regionRings))
      .raw("region", request.regionPath.empty() ? "null" : jsonString(request.regionPath));
  addSolveFields(report, mesh, pins, result, options);
  // null: the library picked its default for the dimension.
  report
      .raw("alpha_inversion",
           options.alphaInversion < 0.0 ? "null" : jsonNumber(options.alphaInversion))
      .raw("history", jsonHistory(result));
  return report.render(true);
}

int runDeform(const std::vector<std::string>& args) {
  const CommandLine line =
      parseCommandLine("deform", args,
                       {"-o", "--mode", "--dim", "--system", "--region-rings", "--region",
                        "--alpha-inv", "--max-iters", "--tolerance", "--report"},
                       {"--path-end"});
  if (line.help) {
    std::fputs(usage().c_str(), stdout);
    return kExitSuccess;
  }
  DeformRequest request = parseDeformRequest(line);
  requireInputFile(request.restPath);
  requireInputFile(request.pinsPath);
  if (!request.regionPath.empty()) requireInputFile(request.regionPath);
  requireOutputDirectory(request.outputPath);
  if (!request.reportPath.empty()) requireOutputDirectory(request.reportPath);

  const moebius::ObjMesh obj = moebius::readObj(request.restPath);
  const moebius::PolygonMesh mesh = buildMesh(obj, request.restPath);
  const std::vector<moebius::Pin> pins = moebius::readPins(request.pinsPath);
  if (!request.regionPath.empty()) {
    request.options.regionVertices = regionVertices(
        readRegion(request.regionPath), request.regionPath, mesh, request.options.regionRings >= 0);
  }
  moebius::DeformResult result;
  // The library names the pin, vertex or mesh problem; the prefix names the file it came from.
  try {
    result = moebius::deform(mesh, pins, request.options);
  } catch (const moebius::InvalidPinsError& error) {
    throw moebius::InvalidPinsError(request.pinsPath + ": " + error.what());
  } catch (const moebius::InvalidArgumentError& error) {
    throw moebius::InvalidArgumentError(request.restPath + ": " + error.what());
  } catch (const moebius::UnsupportedError& error) {
    throw moebius::UnsupportedError(request.restPath + ": " + error.what());
  }

  const bool writeReport = !request.reportPath.empty();
  if (writeReport) {
    writeFileAtomically(request.reportPath, deformReport(request, mesh, pins, result));
  }
  const std::string iterations =
      std::to_string(result.iterations) + (result.iterations == 1 ? " iteration" : " iterations");
  if (!result.converged) {
    const std::string reportNote = writeReport ? "; report in " + request.reportPath : "";
    std::fprintf(stderr, "moebius: error: %s; %s was not written%s\n",
                 moebius::failureMessage(result, request.options.tolerance).c_str(),
                 request.outputPath.c_str(), reportNote.c_str());
    return kExitNotConverged;
  }
  try {
    moebius::writeObj(request.outputPath, obj, result.positions);
  } catch (...) {
    // A report claiming success must not outlive a failed write: nothing is written on error.
    if (writeReport) std::remove(request.reportPath.c_str());
    throw;
  }
  const std::string soft = countSoftPins(pins) == 0 ? std::string()
                                                    : ", max soft pin distance " +
                                                          format("%.3g", result.maxSoftPinError);
  std::printf(
      "deformed %lld vertices (%s) in %s, %.3f s; max pin error %s%s, max constraint error %s\n",
      static_cast<long long>(mesh.numVertices()), solveKind(result, request.options.mode).c_str(),
      iterations.c_str(), result.seconds, format("%.3g", result.maxPinError).c_str(), soft.c_str(),
      format("%.3g", result.maxConstraintError).c_str());
  return kExitSuccess;
}

// ---------------------------------------------------------------------------------------------
// project

struct ProjectRequest {
  std::string restPath, shapePath, pinsPath, outputPath, reportPath;
  double weight = kDefaultProjectionWeight;
  moebius::DeformOptions options;
};

ProjectRequest parseProjectRequest(const CommandLine& line) {
  requirePositionals("project", line, 2, "REST.obj and SHAPE.obj");
  ProjectRequest request;
  request.restPath = line.positionals[0];
  request.shapePath = line.positionals[1];
  request.outputPath = requireValue("project", line, "-o", "OUT.obj");
  if (const std::string* pins = line.value("--pins")) request.pinsPath = *pins;
  if (const std::string* report = line.value("--report")) request.reportPath = *report;
  if (const std::string* mode = line.value("--mode")) request.options.mode = parseMode(*mode);
  if (const std::string* dim = line.value("--dim")) {
    request.options.dimension = parseDimension(*dim);
  }
  if (const std::string* system = line.value("--system")) {
    request.options.system = parseSystem(*system);
  }
  if (const std::string* weight = line.value("--weight")) {
    request.weight = parseFiniteNumber("--weight", *weight);
    if (request.weight <= 0.0) throw UsageError("--weight must be > 0, got '" + *weight + "'");
  }
  if (const std::string* alpha = line.value("--alpha-inv")) {
    request.options.alphaInversion = parseFiniteNumber("--alpha-inv", *alpha);
    if (request.options.alphaInversion < 0.0) {
      throw UsageError("--alpha-inv must be >= 0, got '" + *alpha + "'");
    }
  }
  if (const std::string* iterations = line.value("--max-iters")) {
    request.options.maxIterations = parseInteger("--max-iters", *iterations, 1);
  }
  if (const std::string* tolerance = line.value("--tolerance")) {
    request.options.tolerance = parseFiniteNumber("--tolerance", *tolerance);
    if (request.options.tolerance <= 0.0) {
      throw UsageError("--tolerance must be > 0, got '" + *tolerance + "'");
    }
  }
  return request;
}

std::string projectReport(const ProjectRequest& request, const moebius::PolygonMesh& mesh,
                          const std::vector<moebius::Pin>& pins,
                          const moebius::DeformResult& result) {
  const moebius::DeformOptions& options = request.options;
  const bool space = result.dimension == moebius::Dimension::Space;
  JsonObject report;
  report.string("moebius_version", kVersion)
      .string("rest", request.restPath)
      .string("shape", request.shapePath)
      // null: no pins on top of the pull towards the shape.
      .raw("pins", request.pinsPath.empty() ? "null" : jsonString(request.pinsPath))
      .string("output", request.outputPath)
      .string("mode", modeName(options.mode))
      .string("dimension", space ? "3d" : "2d")
      .raw("system", space ? jsonString(moebius::spaceSystemName(result.system)) : "null")
      .number("weight", request.weight);
  addSolveFields(report, mesh, pins, result, options);
  // null: the library's default for a projection (0).
  report
      .raw("alpha_inversion",
           options.alphaInversion < 0.0 ? "null" : jsonNumber(options.alphaInversion))
      .raw("history", jsonHistory(result));
  return report.render(true);
}

int runProject(const std::vector<std::string>& args) {
  const CommandLine line =
      parseCommandLine("project", args,
                       {"-o", "--mode", "--dim", "--system", "--pins", "--weight", "--alpha-inv",
                        "--max-iters", "--tolerance", "--report"},
                       {});
  if (line.help) {
    std::fputs(usage().c_str(), stdout);
    return kExitSuccess;
  }
  const ProjectRequest request = parseProjectRequest(line);
  requireInputFile(request.restPath);
  requireInputFile(request.shapePath);
  if (!request.pinsPath.empty()) requireInputFile(request.pinsPath);
  requireOutputDirectory(request.outputPath);
  if (!request.reportPath.empty()) requireOutputDirectory(request.reportPath);

  const moebius::ObjMesh rest = moebius::readObj(request.restPath);
  const moebius::ObjMesh shape = moebius::readObj(request.shapePath);
  requireSameMesh(rest, request.restPath, shape, request.shapePath);
  const moebius::PolygonMesh mesh = buildMesh(rest, request.restPath);
  const std::vector<moebius::Pin> pins =
      request.pinsPath.empty() ? std::vector<moebius::Pin>() : moebius::readPins(request.pinsPath);

  moebius::DeformResult result;
  // The library names the pin, vertex or option; the prefix names the file or the pair.
  const std::string pair = request.restPath + " -> " + request.shapePath + ": ";
  try {
    result = moebius::project(mesh, shape.positions, pins, request.weight, request.options);
  } catch (const moebius::InvalidPinsError& error) {
    throw moebius::InvalidPinsError(request.pinsPath + ": " + error.what());
  } catch (const moebius::InvalidArgumentError& error) {
    throw moebius::InvalidArgumentError(pair + error.what());
  } catch (const moebius::UnsupportedError& error) {
    throw moebius::UnsupportedError(pair + error.what());
  }

  const bool writeReport = !request.reportPath.empty();
  if (writeReport) {
    writeFileAtomically(request.reportPath, projectReport(request, mesh, pins, result));
  }
  const std::string iterations =
      std::to_string(result.iterations) + (result.iterations == 1 ? " iteration" : " iterations");
  if (!result.converged) {
    const std::string reportNote = writeReport ? "; report in " + request.reportPath : "";
    std::fprintf(stderr, "moebius: error: %s; %s was not written%s\n",
                 moebius::failureMessage(result, request.options.tolerance).c_str(),
                 request.outputPath.c_str(), reportNote.c_str());
    return kExitNotConverged;
  }
  try {
    moebius::writeObj(request.outputPath, rest, result.positions);
  } catch (...) {
    if (writeReport) std::remove(request.reportPath.c_str());
    throw;
  }
  const std::string distanceTo =
      request.shapePath + (countSoftPins(pins) == 0 ? "" : " and the soft pins' targets");
  std::printf(
      "projected %lld vertices (%s) in %s, %.3f s; distance to %s max %s, rms %s; max pin "
      "error %s, max constraint error %s\n",
      static_cast<long long>(mesh.numVertices()), solveKind(result, request.options.mode).c_str(),
      iterations.c_str(), result.seconds, distanceTo.c_str(),
      format("%.3g", result.maxSoftPinError).c_str(),
      format("%.3g", result.rmsSoftPinError).c_str(), format("%.3g", result.maxPinError).c_str(),
      format("%.3g", result.maxConstraintError).c_str());
  return kExitSuccess;
}

// ---------------------------------------------------------------------------------------------
// interpolate

struct InterpolateRequest {
  std::string firstPath, secondPath, outputPattern, reportPath;
  std::vector<double> times;
  std::vector<std::string> outputPaths;  ///< one a time
  moebius::InterpolationOptions options;
};

/// The --t list: comma-separated finite numbers.
std::vector<double> parseTimes(const std::string& text) {
  std::vector<double> times;
  std::size_t start = 0;
  while (true) {
    const std::size_t comma = text.find(',', start);
    const std::string item =
        text.substr(start, comma == std::string::npos ? std::string::npos : comma - start);
    times.push_back(parseFiniteNumber("--t", item));
    if (comma == std::string::npos) break;
    start = comma + 1;
  }
  return times;
}

/// `pattern` with every `key` replaced by `value`.
std::string replaceAll(std::string pattern, const std::string& key, const std::string& value) {
  for (std::size_t at = pattern.find(key); at != std::string::npos;
       at = pattern.find(key, at + value.size())) {
    pattern.replace(at, key.size(), value);
  }
  return pattern;
}

/// The output file of every time: {t} and {i} in the pattern replaced by the time and its
/// position; several times need one of them, and no two times may share a file.
std::vector<std::string> outputPaths(const std::string& pattern, const std::vector<double>& times) {
  const bool hasPlaceholder =
      pattern.find("{t}") != std::string::npos || pattern.find("{i}") != std::string::npos;
  if (times.size() > 1 && !hasPlaceholder) {
    throw UsageError("-o needs {t} or {i} in the file name when --t lists several times (" +
                     std::to_string(times.size()) + " given), e.g. -o out_{t}.obj");
  }
  std::vector<std::string> paths;
  std::map<std::string, std::size_t> seen;
  for (std::size_t i = 0; i < times.size(); ++i) {
    const std::string path =
        replaceAll(replaceAll(pattern, "{t}", format("%g", times[i])), "{i}", std::to_string(i));
    const auto [found, inserted] = seen.emplace(path, i);
    if (!inserted) {
      throw UsageError("--t values " + std::to_string(found->second) + " (" +
                       format("%g", times[found->second]) + ") and " + std::to_string(i) + " (" +
                       format("%g", times[i]) + ") would both write " + path + "; use {i} in -o");
    }
    paths.push_back(path);
  }
  return paths;
}

InterpolateRequest parseInterpolateRequest(const CommandLine& line) {
  requirePositionals("interpolate", line, 2, "A.obj and B.obj");
  InterpolateRequest request;
  request.firstPath = line.positionals[0];
  request.secondPath = line.positionals[1];
  request.outputPattern = requireValue("interpolate", line, "-o", "OUT.obj");
  request.times = parseTimes(requireValue("interpolate", line, "--t", "T"));
  request.outputPaths = outputPaths(request.outputPattern, request.times);
  request.options.metricConformal = line.flag("--mc");
  if (const std::string* report = line.value("--report")) request.reportPath = *report;
  if (const std::string* dim = line.value("--dim")) {
    request.options.dimension = parseDimension(*dim);
  }
  if (const std::string* iterations = line.value("--max-iters")) {
    request.options.maxIterations = parseInteger("--max-iters", *iterations, 1);
  }
  if (const std::string* tolerance = line.value("--tolerance")) {
    request.options.tolerance = parseFiniteNumber("--tolerance", *tolerance);
    if (request.options.tolerance <= 0.0) {
      throw UsageError("--tolerance must be > 0, got '" + *tolerance + "'");
    }
  }
  return request;
}

/// Largest |log|Gamma|| (the MC error of the pair) and largest angle of the Möbius errors.
std::pair<double, double> errorPeaks(const moebius::Interpolator& interpolator) {
  const moebius::Vector modulus = interpolator.errorModulus();
  const moebius::Vector angle = interpolator.errorAngle();
  double logModulus = 0.0;
  for (Index e = 0; e < modulus.size(); ++e) {
    logModulus = std::max(logModulus, std::abs(std::log(modulus[e])));
  }
  return {logModulus, angle.size() == 0 ? 0.0 : angle.maxCoeff()};
}

std::string interpolateReport(const InterpolateRequest& request, const moebius::PolygonMesh& mesh,
                              const moebius::Interpolator& interpolator,
                              const std::vector<moebius::InterpolationResult>& results) {
  bool converged = true;
  long long iterations = 0;
  double seconds = 0.0;
  double energy = 0.0;
  double constraintError = 0.0;
  std::string samples = "[";
  for (std::size_t s = 0; s < results.size(); ++s) {
    const moebius::InterpolationResult& result = results[s];
    converged = converged && result.converged;
    iterations += result.iterations;
    seconds += result.seconds;
    energy = std::max(energy, result.energy);
    constraintError = std::max(constraintError, result.maxConstraintError);
    JsonObject entry;
    entry.number("t", result.t)
        .string("output", request.outputPaths[s])
        .boolean("converged", result.converged)
        .integer("iterations", result.iterations)
        .number("seconds", result.seconds)
        .number("energy", result.energy)
        .number("max_constraint_error", result.maxConstraintError);
    samples += (s == 0 ? "\n    " : ",\n    ") + entry.render(false);
  }
  samples += results.empty() ? "]" : "\n  ]";
  std::string times;
  if (request.times.size() == 1) {
    times = jsonNumber(request.times[0]);
  } else {
    times = "[";
    for (std::size_t s = 0; s < request.times.size(); ++s) {
      times += (s == 0 ? "" : ", ") + jsonNumber(request.times[s]);
    }
    times += "]";
  }
  const auto [logModulus, angle] = errorPeaks(interpolator);
  const moebius::InterpolationOptions& options = request.options;
  JsonObject report;
  report.string("moebius_version", kVersion)
      .string("from", request.firstPath)
      .string("to", request.secondPath)
      .string("output", request.outputPattern)
      .boolean("mc", options.metricConformal)
      .string("dimension", interpolator.dimension() == moebius::Dimension::Space ? "3d" : "2d")
      .integer("vertices", mesh.numVertices())
      .integer("faces", mesh.numFaces())
      .integer("interior_edges", static_cast<long long>(mesh.interiorFlaps().size()))
      .raw("t", times)
      .boolean("converged", converged)
      .integer("iterations", iterations)
      .number("seconds", seconds)
      .number("energy", energy)
      .number("max_constraint_error", constraintError)
      // null: interpolation has no pins.
      .raw("max_pin_error", "null")
      .number("tolerance", options.tolerance)
      .integer("max_iterations", options.maxIterations)
      .number("extraction_seconds", interpolator.extractionSeconds())
      .integer("extraction_iterations", interpolator.extractionIterations())
      .number("error_log_modulus_max", logModulus)
      .number("error_angle_max", angle)
      .raw("samples", samples);
  return report.render(true);
}

int runInterpolate(const std::vector<std::string>& args) {
  const CommandLine line =
      parseCommandLine("interpolate", args,
                       {"-o", "--t", "--dim", "--max-iters", "--tolerance", "--report"}, {"--mc"});
  if (line.help) {
    std::fputs(usage().c_str(), stdout);
    return kExitSuccess;
  }
  const InterpolateRequest request = parseInterpolateRequest(line);
  requireInputFile(request.firstPath);
  requireInputFile(request.secondPath);
  for (const std::string& path : request.outputPaths) requireOutputDirectory(path);
  if (!request.reportPath.empty()) requireOutputDirectory(request.reportPath);

  const moebius::ObjMesh first = moebius::readObj(request.firstPath);
  const moebius::ObjMesh second = moebius::readObj(request.secondPath);
  requireSameMesh(first, request.firstPath, second, request.secondPath);
  const moebius::PolygonMesh mesh = buildMesh(first, request.firstPath);
  buildMesh(second, request.secondPath);

  // The library names the face, edge or vertex; the prefix names the pair of files.
  const std::string pair = request.firstPath + " -> " + request.secondPath + ": ";
  std::unique_ptr<moebius::Interpolator> interpolator;
  std::vector<moebius::InterpolationResult> results;
  try {
    interpolator = std::make_unique<moebius::Interpolator>(mesh, second.positions, request.options);
    for (const double t : request.times) results.push_back(interpolator->at(t));
  } catch (const moebius::IncompatibleMeshesError& error) {
    throw moebius::IncompatibleMeshesError(pair + error.what());
  } catch (const moebius::InvalidMeshError& error) {
    throw moebius::InvalidMeshError(pair + error.what());
  } catch (const moebius::InvalidArgumentError& error) {
    throw moebius::InvalidArgumentError(pair + error.what());
  } catch (const moebius::UnsupportedError& error) {
    throw moebius::UnsupportedError(pair + error.what());
  }

  const bool writeReport = !request.reportPath.empty();
  if (writeReport) {
    writeFileAtomically(request.reportPath,
                        interpolateReport(request, mesh, *interpolator, results));
  }
  const auto failed =
      std::find_if(results.begin(), results.end(),
                   [](const moebius::InterpolationResult& result) { return !result.converged; });
  if (failed != results.end()) {
    const std::string reportNote = writeReport ? "; report in " + request.reportPath : "";
    const std::string notWritten =
        results.size() == 1
            ? request.outputPaths[0] + " was not written"
            : "none of the " + std::to_string(results.size()) + " output files was written";
    std::fprintf(stderr, "moebius: error: %s; %s%s\n",
                 moebius::failureMessage(*failed, request.options.tolerance).c_str(),
                 notWritten.c_str(), reportNote.c_str());
    return kExitNotConverged;
  }
  std::size_t written = 0;
  try {
    for (; written < results.size(); ++written) {
      moebius::writeObj(request.outputPaths[written], first, results[written].positions);
    }
  } catch (...) {
    // Nothing is written on error: neither the files before the failed one nor the report.
    for (std::size_t s = 0; s < written; ++s) std::remove(request.outputPaths[s].c_str());
    if (writeReport) std::remove(request.reportPath.c_str());
    throw;
  }
  std::string kind = interpolator->dimension() == moebius::Dimension::Space ? "3D" : "2D";
  if (request.options.metricConformal) kind += ", mc";
  std::printf("interpolated %lld vertices (%s), extraction %.3f s\n",
              static_cast<long long>(mesh.numVertices()), kind.c_str(),
              interpolator->extractionSeconds());
  for (std::size_t s = 0; s < results.size(); ++s) {
    const moebius::InterpolationResult& result = results[s];
    std::printf("  t = %s: %d iteration%s, %.3f s, max constraint error %s -> %s\n",
                format("%g", result.t).c_str(), result.iterations,
                result.iterations == 1 ? "" : "s", result.seconds,
                format("%.3g", result.maxConstraintError).c_str(), request.outputPaths[s].c_str());
  }
  return kExitSuccess;
}

// ---------------------------------------------------------------------------------------------
// measure

struct Summary {
  double max = 0.0;
  double mean = 0.0;
};

/// Largest and mean value; 0 for no values (no error to report), NaN when any value is NaN.
Summary summarize(const moebius::Vector& values) {
  if (values.size() == 0) return {};
  return {values.hasNaN() ? NAN : values.maxCoeff(), values.mean()};
}

int runMeasure(const std::vector<std::string>& args) {
  const CommandLine line = parseCommandLine("measure", args, {}, {"--json"});
  if (line.help) {
    std::fputs(usage().c_str(), stdout);
    return kExitSuccess;
  }
  requirePositionals("measure", line, 2, "REST.obj and DEFORMED.obj");
  const std::string& restPath = line.positionals[0];
  const std::string& deformedPath = line.positionals[1];
  requireInputFile(restPath);
  requireInputFile(deformedPath);

  const moebius::ObjMesh rest = moebius::readObj(restPath);
  const moebius::ObjMesh deformed = moebius::readObj(deformedPath);
  requireSameMesh(rest, restPath, deformed, deformedPath);
  const moebius::PolygonMesh mesh = buildMesh(rest, restPath);
  const moebius::DeformationMeasures measures =
      moebius::measureDeformation(mesh, deformed.positions);

  const Summary quasiconformal = summarize(measures.quasiconformal);
  const Summary metricConformal = summarize(measures.metricConformal);
  const Summary intersectionAngle = summarize(measures.intersectionAngle);
  const Summary concyclicity = summarize(measures.concyclicity);
  const Summary polygonCrossRatio = summarize(measures.polygonCrossRatio);
  const long long interiorEdges = static_cast<long long>(mesh.interiorFlaps().size());
  const bool flipsMeasured = measures.flippedFaces >= 0;

  if (line.flag("--json")) {
    JsonObject json;
    json.number("quasiconformal_max", quasiconformal.max)
        .number("quasiconformal_mean", quasiconformal.mean)
        .number("mc_max", metricConformal.max)
        .number("mc_mean", metricConformal.mean)
        .number("iap_max", intersectionAngle.max)
        .number("iap_mean", intersectionAngle.mean)
        .number("concyclicity_max", concyclicity.max)
        .number("polygon_cross_ratio_max", polygonCrossRatio.max)
        // null: flips are only defined when both shapes are planar.
        .raw("flipped_faces",
             flipsMeasured ? std::to_string(measures.flippedFaces) : std::string("null"))
        .integer("interior_edges", interiorEdges)
        .integer("faces", mesh.numFaces());
    std::fputs(json.render(true).c_str(), stdout);
    return kExitSuccess;
  }
  std::printf("%s against %s: %lld faces, %lld interior edges\n", deformedPath.c_str(),
              restPath.c_str(), static_cast<long long>(mesh.numFaces()), interiorEdges);
  std::printf("%-22s %-14s %s\n", "measure", "max", "mean");
  const auto row = [](const char* name, const Summary& summary, bool withMean) {
    std::printf("%-22s %-14s %s\n", name, format("%.6g", summary.max).c_str(),
                withMean ? format("%.6g", summary.mean).c_str() : "-");
  };
  row("quasiconformal", quasiconformal, true);
  row("metric_conformal", metricConformal, true);
  row("intersection_angle", intersectionAngle, true);
  row("concyclicity", concyclicity, false);
  row("polygon_cross_ratio", polygonCrossRatio, false);
  std::printf(
      "%-22s %s\n", "flipped_faces",
      flipsMeasured ? std::to_string(measures.flippedFaces).c_str() : "n/a (needs planar shapes)");
  return kExitSuccess;
}

// ---------------------------------------------------------------------------------------------

int run(const std::vector<std::string>& args) {
  if (args.empty()) {
    std::fputs(usage().c_str(), stderr);
    std::fputs("moebius: error: no command given\n", stderr);
    return kExitBadInput;
  }
  const std::string& command = args[0];
  const std::vector<std::string> rest(args.begin() + 1, args.end());
  if (command == "-h" || command == "--help" || command == "help") {
    std::fputs(usage().c_str(), stdout);
    return kExitSuccess;
  }
  if (command == "--version") {
    std::printf("moebius %s\n", kVersion);
    return kExitSuccess;
  }
  if (command == "deform") return runDeform(rest);
  if (command == "project") return runProject(rest);
  if (command == "interpolate") return runInterpolate(rest);
  if (command == "measure") return runMeasure(rest);
  throw UsageError("unknown command '" + command +
                   "' (expected deform, project, interpolate or measure)");
}

void printError(const char* message) { std::fprintf(stderr, "moebius: error: %s\n", message); }

}  // namespace

int main(int argc, char** argv) {
  try {
    return run(std::vector<std::string>(argv + 1, argv + argc));
  } catch (const UsageError& error) {
    printError(error.what());
    std::fputs("Run 'moebius --help' for usage.\n", stderr);
  } catch (const moebius::Error& error) {
    printError(error.what());
  } catch (const std::bad_alloc&) {
    printError("out of memory");
  } catch (const std::exception& error) {
    printError(error.what());
  } catch (...) {
    printError("unexpected internal error");
  }
  return kExitBadInput;
}
