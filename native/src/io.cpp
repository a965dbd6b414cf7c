// OBJ and pin-file reading and writing.
//
// Files are read whole and parsed with pointers and std::from_chars (locale independent, no
// iostream per token), so a 3 MB mesh parses in milliseconds. Every byte sequence either parses
// or ends in a ParseError "NAME:LINE: what is wrong" (only running out of memory is not one).
//
// Choices the header leaves open:
// - OBJ statements of the OBJ specification that do not describe polygon geometry (vn, vp, o, g,
//   s, usemtl, mtllib, l, p, free-form curves and surfaces, display attributes) are ignored; an
//   unknown statement is a ParseError, so a file of another format fails on its first line.
// - `#` starts a comment at the start of a line or at the start of a token, in OBJ and pin files.
// - Numbers accept what std::from_chars accepts plus a leading '+'; "nan" and "inf" parse but are
//   rejected right away (with the line) for `v`, `vt` and pin targets; values that overflow a
//   double are a ParseError, values that underflow become zero as strtod would make them.
// - `vt` needs at least u (OBJ makes v optional, it defaults to 0); `v` needs x y z; further
//   numbers (w, vertex colours) must be numbers and are ignored.
// - Face corners are resolved against the v/vt/vn lines read so far (OBJ forbids forward
//   references); normal indices are checked and dropped.
// - A file without vertices or faces parses to an empty mesh; mesh validation reports it.
// - A UTF-8 byte order mark at the start of a file is skipped.
#include "moebius/io.h"

#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <string_view>
#include <system_error>

namespace moebius {
namespace {

bool isBlank(char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\v' || c == '\f'; }

bool isDigit(char c) { return c >= '0' && c <= '9'; }

/// The token in quotes for an error message, with unprintable bytes escaped and long tokens cut.
std::string quoted(std::string_view token) {
  constexpr size_t kMaxShownBytes = 40;
  std::string out = "'";
  for (size_t i = 0; i < token.size() && i < kMaxShownBytes; ++i) {
    const auto byte = static_cast<unsigned char>(token[i]);
    if (byte >= 0x20 && byte < 0x7f) {
      out += static_cast<char>(byte);
    } else {
      char escaped[8];
      std::snprintf(escaped, sizeof escaped, "\\x%02x", byte);
      out += escaped;
    }
  }
  if (token.size() > kMaxShownBytes) out += "...";
  out += "'";
  return out;
}

/// "1 vertex", "694 vertices".
std::string countOf(Index count, const char* singular, const char* plural) {
  return std::to_string(count) + " " + (count == 1 ? singular : plural);
}

std::string systemReason(int error) { return std::system_category().message(error); }

[[noreturn]] void throwAt(const std::string& name, Index line, const std::string& what) {
  throw ParseError(name + ":" + std::to_string(line) + ": " + what);
}

/// Lines of a text, split at '\n' (a '\r' before it is left to the tokenizers, which skip it).
class LineReader {
 public:
  explicit LineReader(std::string_view text) : next_(text.data()), end_(text.data() + text.size()) {
    constexpr std::string_view kByteOrderMark = "\xEF\xBB\xBF";
    if (text.substr(0, kByteOrderMark.size()) == kByteOrderMark) next_ += kByteOrderMark.size();
  }

  /// The next line, false after the last one.
  bool next(std::string_view* line) {
    if (next_ == nullptr) return false;
    ++number_;
    const auto* newline = static_cast<const char*>(std::memchr(next_, '\n', end_ - next_));
    const char* lineEnd = newline != nullptr ? newline : end_;
    *line = std::string_view(next_, lineEnd - next_);
    next_ = newline != nullptr ? newline + 1 : nullptr;
    return true;
  }

  /// 1-based number of the line last returned.
  Index number() const { return number_; }

 private:
  const char* next_;
  const char* end_;
  Index number_ = 0;
};

/// Whitespace-separated tokens of one line, up to a comment.
class TokenReader {
 public:
  explicit TokenReader(std::string_view line)
      : next_(line.data()), end_(line.data() + line.size()) {}

  /// The next token, false at the end of the line or at a token starting with '#'.
  bool next(std::string_view* token) {
    while (next_ < end_ && isBlank(*next_)) ++next_;
    if (next_ == end_ || *next_ == '#') return false;
    const char* start = next_;
    while (next_ < end_ && !isBlank(*next_)) ++next_;
    *token = std::string_view(start, next_ - start);
    return true;
  }

 private:
  const char* next_;
  const char* end_;
};

enum class NumberStatus { kOk, kInvalid, kOutOfRange };

/// True when a number that std::from_chars found out of range is tiny rather than huge: the sign
/// of its decimal exponent (saturated, so exponents of any length are safe) decides.
bool isUnderflow(std::string_view text) {
  constexpr Index kExponentCap = Index{1} << 50;
  size_t i = 0;
  if (i < text.size() && (text[i] == '-' || text[i] == '+')) ++i;
  Index integerDigits = 0;
  Index fractionZeros = 0;
  bool seenNonzero = false;
  for (; i < text.size() && isDigit(text[i]); ++i) {
    if (seenNonzero || text[i] != '0') {
      seenNonzero = true;
      ++integerDigits;
    }
  }
  if (i < text.size() && text[i] == '.') {
    for (++i; i < text.size() && isDigit(text[i]); ++i) {
      if (seenNonzero) continue;
      if (text[i] == '0') {
        ++fractionZeros;
      } else {
        seenNonzero = true;
      }
    }
  }
  Index magnitude = integerDigits > 0 ? integerDigits - 1 : -fractionZeros - 1;
  if (i < text.size() && (text[i] == 'e' || text[i] == 'E')) {
    ++i;
    const bool negativeExponent = i < text.size() && text[i] == '-';
    if (i < text.size() && (text[i] == '-' || text[i] == '+')) ++i;
    Index exponent = 0;
    for (; i < text.size() && isDigit(text[i]); ++i) {
      exponent = std::min(exponent * 10 + (text[i] - '0'), kExponentCap);
    }
    magnitude += negativeExponent ? -exponent : exponent;
  }
  return magnitude < 0;
}

/// Skips one leading '+', which std::from_chars does not accept, unless a sign follows it.
const char* skipPlus(const char* first, const char* last) {
  if (last - first >= 2 && first[0] == '+' && first[1] != '-' && first[1] != '+') return first + 1;
  return first;
}

/// Parses the whole token as a double (strtod syntax without hexadecimal, locale independent).
NumberStatus parseDouble(std::string_view token, double* value) {
  const char* last = token.data() + token.size();
  const char* first = skipPlus(token.data(), last);
  const auto [end, error] = std::from_chars(first, last, *value);
  if (error == std::errc::invalid_argument || end != last) return NumberStatus::kInvalid;
  if (error == std::errc::result_out_of_range) {
    if (!isUnderflow(token)) return NumberStatus::kOutOfRange;
    *value = *first == '-' ? -0.0 : 0.0;
  }
  return NumberStatus::kOk;
}

/// Parses the whole token as a decimal integer with an optional sign.
NumberStatus parseInteger(std::string_view token, Index* value) {
  const char* last = token.data() + token.size();
  const char* first = skipPlus(token.data(), last);
  const auto [end, error] = std::from_chars(first, last, *value);
  if (error == std::errc::invalid_argument || end != last) return NumberStatus::kInvalid;
  if (error == std::errc::result_out_of_range) return NumberStatus::kOutOfRange;
  return NumberStatus::kOk;
}

/// OBJ statements that carry nothing a polygon mesh deformation uses.
bool isIgnoredObjStatement(std::string_view keyword) {
  static constexpr std::string_view kIgnored[] = {
      "vp",     "o",      "g",          "s",         "usemtl", "mtllib",   "l",        "p",
      "cstype", "deg",    "bmat",       "step",      "curv",   "curv2",    "surf",     "parm",
      "trim",   "hole",   "scrv",       "sp",        "end",    "con",      "mg",       "lod",
      "usemap", "maplib", "shadow_obj", "trace_obj", "bevel",  "c_interp", "d_interp", "ctech",
      "stech",  "call",   "csh",        "res"};
  return std::find(std::begin(kIgnored), std::end(kIgnored), keyword) != std::end(kIgnored);
}

/// What an OBJ index refers to, for resolving it and naming it in messages.
struct IndexKind {
  const char* name;      ///< "vertex"
  const char* zeroName;  ///< "face", for "face index 0 is invalid"
  const char* singular;  ///< "vertex"
  const char* plural;    ///< "vertices"
};

constexpr IndexKind kVertexIndex{"vertex", "face", "vertex", "vertices"};
constexpr IndexKind kTexcoordIndex{"texture", "texture", "texture coordinate",
                                   "texture coordinates"};
constexpr IndexKind kNormalIndex{"normal", "normal", "normal", "normals"};

class ObjParser {
 public:
  explicit ObjParser(const std::string& name) : name_(name) {}

  ObjMesh parse(std::string_view text) {
    LineReader lines(text);
    std::string_view line;
    while (lines.next(&line)) {
      lineNumber_ = lines.number();
      TokenReader tokens(line);
      std::string_view keyword;
      if (!tokens.next(&keyword)) continue;
      if (keyword == "v") {
        parseVertex(tokens);
      } else if (keyword == "vt") {
        parseTexcoord(tokens);
      } else if (keyword == "f" || keyword == "fo") {
        parseFace(tokens);
      } else if (keyword == "vn") {
        ++numNormals_;
      } else if (!isIgnoredObjStatement(keyword)) {
        fail("unknown OBJ statement " + quoted(keyword));
      }
    }
    return finish();
  }

 private:
  [[noreturn]] void fail(const std::string& what) const { throwAt(name_, lineNumber_, what); }

  Index numVertices() const { return static_cast<Index>(positions_.size() / 3); }
  Index numTexcoords() const { return static_cast<Index>(texcoords_.size() / 2); }

  /// A number of a `v` or `vt` line.
  double parseNumber(std::string_view token) const {
    double value = 0;
    switch (parseDouble(token, &value)) {
      case NumberStatus::kInvalid:
        fail("invalid number " + quoted(token));
      case NumberStatus::kOutOfRange:
        fail("number " + quoted(token) + " is out of range");
      case NumberStatus::kOk:
        break;
    }
    return value;
  }

  /// Reads the `keep` leading numbers of a `v` or `vt` line (at least `required` of them, missing
  /// ones are 0) into `stored`, then checks that the rest of the line is numbers too.
  /// `element` and `index` name the vertex or texture coordinate in the non-finite message.
  void parseNumbers(TokenReader& tokens, int required, int keep, const char* keyword,
                    const char* element, Index index, std::vector<double>* stored) {
    std::string_view token;
    int count = 0;
    for (; count < keep && tokens.next(&token); ++count) {
      const double value = parseNumber(token);
      if (!std::isfinite(value)) {
        fail("coordinate " + quoted(token) + " of " + element + " " + std::to_string(index) +
             " is not finite");
      }
      stored->push_back(value);
    }
    if (count < required) {
      fail("expected " + std::to_string(required) + " coordinate" + (required == 1 ? "" : "s") +
           " after '" + keyword + "'");
    }
    for (; count < keep; ++count) stored->push_back(0.0);
    while (tokens.next(&token)) parseNumber(token);
  }

  void parseVertex(TokenReader& tokens) {
    parseNumbers(tokens, 3, 3, "v", "vertex", numVertices(), &positions_);
  }

  void parseTexcoord(TokenReader& tokens) {
    parseNumbers(tokens, 1, 2, "vt", "texture coordinate", numTexcoords(), &texcoords_);
  }

  /// The 0-based index of an OBJ index (1-based, or negative: relative to `count` so far).
  Index resolveIndex(std::string_view text, Index count, const IndexKind& kind) const {
    // Built only on failure: this runs for every face corner.
    const auto outOfRange = [&](const std::string& shown) {
      fail(std::string(kind.name) + " index " + shown + " is out of range (" +
           countOf(count, kind.singular, kind.plural) + " so far)");
    };
    Index index = 0;
    switch (parseInteger(text, &index)) {
      case NumberStatus::kInvalid:
        fail(std::string(kind.name) + " index " + quoted(text) + " is not an integer");
      case NumberStatus::kOutOfRange:
        outOfRange(quoted(text));
      case NumberStatus::kOk:
        break;
    }
    if (index == 0) {
      fail(std::string(kind.zeroName) + " index 0 is invalid (OBJ indices start at 1)");
    }
    const Index resolved = index > 0 ? index - 1 : count + index;
    if (resolved < 0 || resolved >= count) {
      outOfRange(std::to_string(index));
    }
    return resolved;
  }

  /// One face corner: `v`, `v/vt`, `v/vt/vn` or `v//vn`.
  void parseCorner(std::string_view token) {
    const auto invalid = [&] {
      fail("invalid face vertex " + quoted(token) + " (expected v, v/vt, v/vt/vn or v//vn)");
    };
    const size_t firstSlash = token.find('/');
    const std::string_view vertexText = token.substr(0, firstSlash);
    std::string_view texcoordText;
    std::string_view normalText;
    bool hasNormal = false;
    if (firstSlash != std::string_view::npos) {
      const std::string_view rest = token.substr(firstSlash + 1);
      const size_t secondSlash = rest.find('/');
      texcoordText = rest.substr(0, secondSlash);
      if (secondSlash != std::string_view::npos) {
        normalText = rest.substr(secondSlash + 1);
        hasNormal = true;
        if (normalText.empty() || normalText.find('/') != std::string_view::npos) invalid();
      } else if (texcoordText.empty()) {
        invalid();
      }
    }
    if (vertexText.empty()) invalid();
    cornerVertices_.push_back(resolveIndex(vertexText, numVertices(), kVertexIndex));
    if (!texcoordText.empty()) {
      cornerTexcoords_.push_back(resolveIndex(texcoordText, numTexcoords(), kTexcoordIndex));
    }
    if (hasNormal) resolveIndex(normalText, numNormals_, kNormalIndex);
    if (cornerTexcoords_.size() != 0 && cornerTexcoords_.size() != cornerVertices_.size()) {
      fail("face mixes corners with and without texture coordinates");
    }
  }

  void parseFace(TokenReader& tokens) {
    cornerVertices_.clear();
    cornerTexcoords_.clear();
    std::string_view token;
    while (tokens.next(&token)) parseCorner(token);
    if (cornerVertices_.size() < 3) {
      fail("face has " + countOf(static_cast<Index>(cornerVertices_.size()), "vertex", "vertices") +
           " (at least 3 needed)");
    }
    const bool hasTexcoords = !cornerTexcoords_.empty();
    if (firstFaceLine_ == 0) {
      firstFaceLine_ = lineNumber_;
      firstFaceHasTexcoords_ = hasTexcoords;
    } else if (hasTexcoords != firstFaceHasTexcoords_) {
      const std::string firstFace = "the face on line " + std::to_string(firstFaceLine_);
      fail(hasTexcoords ? "face has texture coordinates but " + firstFace + " has none"
                        : "face has no texture coordinates but " + firstFace + " has them");
    }
    faces_.add(cornerVertices_);
    if (hasTexcoords) faceTexcoords_.add(cornerTexcoords_);
  }

  ObjMesh finish() {
    ObjMesh mesh;
    mesh.positions = Eigen::Map<const Positions>(positions_.data(), numVertices(), 3);
    mesh.texcoords =
        Eigen::Map<const decltype(mesh.texcoords)>(texcoords_.data(), numTexcoords(), 2);
    mesh.faces = std::move(faces_);
    mesh.faceTexcoords = std::move(faceTexcoords_);
    return mesh;
  }

  const std::string& name_;
  Index lineNumber_ = 0;
  std::vector<double> positions_;  ///< x y z per vertex
  std::vector<double> texcoords_;  ///< u v per texture coordinate
  Index numNormals_ = 0;
  PolygonList faces_;
  PolygonList faceTexcoords_;
  Index firstFaceLine_ = 0;  ///< 0 until the first face, which sets whether faces have vt
  bool firstFaceHasTexcoords_ = false;
  std::vector<Index> cornerVertices_;  ///< of the face being parsed
  std::vector<Index> cornerTexcoords_;
};

/// Splits a pin line into fields separated by whitespace or one comma (with optional whitespace
/// around it), up to a '#' comment. False when a comma leaves a field empty.
bool splitPinFields(std::string_view line, std::vector<std::string_view>* fields) {
  fields->clear();
  const char* next = line.data();
  const char* end = line.data() + line.size();
  const auto skipBlanks = [&] {
    while (next < end && isBlank(*next)) ++next;
  };
  bool afterComma = false;
  for (;;) {
    skipBlanks();
    if (next == end || *next == '#') return !afterComma;
    if (*next == ',') return false;
    const char* start = next;
    while (next < end && !isBlank(*next) && *next != ',') ++next;
    fields->emplace_back(start, next - start);
    skipBlanks();
    afterComma = next < end && *next == ',';
    if (afterComma) ++next;
  }
}

Pin parsePin(const std::vector<std::string_view>& fields, const std::string& name, Index line) {
  const std::string_view indexText = fields[0];
  Pin pin{0, Vector3::Zero()};
  switch (parseInteger(indexText, &pin.vertex)) {
    case NumberStatus::kInvalid:
      throwAt(name, line, "vertex index " + quoted(indexText) + " is not an integer");
    case NumberStatus::kOutOfRange:
      throwAt(name, line,
              "vertex index " + quoted(indexText) +
                  (indexText[0] == '-' ? " is negative" : " is too large"));
    case NumberStatus::kOk:
      break;
  }
  if (pin.vertex < 0) {
    throwAt(name, line, "vertex index " + std::to_string(pin.vertex) + " is negative");
  }
  for (int axis = 0; axis < 3; ++axis) {
    const std::string_view token = fields[axis + 1];
    switch (parseDouble(token, &pin.target[axis])) {
      case NumberStatus::kInvalid:
        throwAt(name, line, "coordinate " + quoted(token) + " is not a number");
      case NumberStatus::kOutOfRange:
        throwAt(name, line, "coordinate " + quoted(token) + " is out of range");
      case NumberStatus::kOk:
        break;
    }
  }
  if (!pin.target.allFinite()) {
    throwAt(name, line, "target of vertex " + std::to_string(pin.vertex) + " is not finite");
  }
  if (fields.size() == 5 && fields[4] != "hard") {
    const std::string_view token = fields[4];
    if (parseDouble(token, &pin.weight) != NumberStatus::kOk || !(pin.weight > 0.0) ||
        !std::isfinite(pin.weight)) {
      throwAt(name, line,
              "weight " + quoted(token) + " is not a positive number (or 'hard' for an exact pin)");
    }
  }
  return pin;
}

/// The whole file; ParseError "PATH: cannot open file (reason)" when it cannot be read.
std::string readFile(const std::string& path) {
  const auto fail = [&](int error) {
    throw ParseError(path + ": cannot open file (" + systemReason(error) + ")");
  };
  std::FILE* file = std::fopen(path.c_str(), "rb");
  if (file == nullptr) fail(errno);
  struct stat status {};
  if (::fstat(::fileno(file), &status) == 0 && S_ISDIR(status.st_mode)) {
    std::fclose(file);
    fail(EISDIR);
  }
  std::string text;
  if (S_ISREG(status.st_mode) && status.st_size > 0) text.reserve(status.st_size);
  char buffer[1 << 16];
  size_t count = 0;
  while ((count = std::fread(buffer, 1, sizeof buffer, file)) > 0) text.append(buffer, count);
  const int error = errno;
  const bool failed = std::ferror(file) != 0;
  std::fclose(file);
  if (failed) fail(error);
  return text;
}

/// Writes `content` to "PATH.tmp-<pid>", then renames it over PATH; the temporary file is removed
/// on any failure, so PATH is either untouched or complete.
void writeFileAtomically(const std::string& path, const std::string& content) {
  const std::string temporary = path + ".tmp-" + std::to_string(::getpid());
  const auto fail = [&](int error) {
    throw Error(path + ": cannot write file (" + systemReason(error) + ")");
  };
  std::FILE* file = std::fopen(temporary.c_str(), "wb");
  if (file == nullptr) fail(errno);
  int error = 0;
  if (std::fwrite(content.data(), 1, content.size(), file) != content.size()) error = errno;
  if (error == 0 && std::fflush(file) != 0) error = errno;
  // Data must be on disk before the rename makes it visible, or a crash could expose a hole.
  if (error == 0 && ::fsync(::fileno(file)) != 0) error = errno;
  if (std::fclose(file) != 0 && error == 0) error = errno;
  if (error == 0 && std::rename(temporary.c_str(), path.c_str()) != 0) error = errno;
  if (error != 0) {
    std::remove(temporary.c_str());
    fail(error);
  }
}

void appendNumber(std::string* out, double value) {
  char buffer[32];
  const auto result = std::to_chars(buffer, buffer + sizeof buffer, value);
  out->append(buffer, result.ptr);
}

void appendNumber(std::string* out, Index value) {
  char buffer[24];
  const auto result = std::to_chars(buffer, buffer + sizeof buffer, value);
  out->append(buffer, result.ptr);
}

/// InvalidArgumentError unless `list` is well formed with indices in [0, count).
void checkPolygonList(const PolygonList& list, Index count, const char* what) {
  const auto fail = [&](const std::string& problem) {
    throw InvalidArgumentError(std::string("writeObj: ") + what + " " + problem);
  };
  if (list.offsets.empty() || list.offsets.front() != 0 ||
      list.offsets.back() != static_cast<Index>(list.indices.size()) ||
      !std::is_sorted(list.offsets.begin(), list.offsets.end())) {
    fail("have inconsistent offsets");
  }
  for (Index f = 0; f < list.size(); ++f) {
    for (Index corner = 0; corner < list.degree(f); ++corner) {
      const Index index = list.vertex(f, corner);
      if (index < 0 || index >= count) {
        fail("of face " + std::to_string(f) + " use index " + std::to_string(index) +
             ", out of range [0, " + std::to_string(count) + ")");
      }
    }
  }
}

}  // namespace

ObjMesh parseObj(const std::string& text, const std::string& name) {
  return ObjParser(name).parse(text);
}

ObjMesh readObj(const std::string& path) { return parseObj(readFile(path), path); }

void writeObj(const std::string& path, const ObjMesh& mesh, const Positions& positions) {
  if (positions.rows() != mesh.positions.rows()) {
    throw InvalidArgumentError("writeObj: positions have " + std::to_string(positions.rows()) +
                               " rows but the mesh has " + std::to_string(mesh.positions.rows()) +
                               " vertices");
  }
  const bool withTexcoords = mesh.faceTexcoords.size() > 0 || !mesh.faceTexcoords.indices.empty();
  checkPolygonList(mesh.faces, positions.rows(), "faces");
  if (withTexcoords) {
    if (mesh.faceTexcoords.offsets != mesh.faces.offsets) {
      throw InvalidArgumentError(
          "writeObj: faceTexcoords must have the same layout as faces or be empty");
    }
    checkPolygonList(mesh.faceTexcoords, mesh.texcoords.rows(), "faceTexcoords");
  }
  // A non-finite number would make a file that readObj rejects.
  for (Index v = 0; v < positions.rows(); ++v) {
    if (!positions.row(v).allFinite()) {
      throw InvalidArgumentError("writeObj: position of vertex " + std::to_string(v) +
                                 " is not finite");
    }
  }
  for (Index t = 0; t < mesh.texcoords.rows(); ++t) {
    if (!mesh.texcoords.row(t).allFinite()) {
      throw InvalidArgumentError("writeObj: texture coordinate " + std::to_string(t) +
                                 " is not finite");
    }
  }

  std::string content;
  content.reserve(static_cast<size_t>(positions.rows()) * 64 +
                  static_cast<size_t>(mesh.texcoords.rows()) * 44 +
                  mesh.faces.indices.size() * (withTexcoords ? 16 : 8) + 64);
  content += "# Moebius Deform: " + std::to_string(positions.rows()) + " vertices, " +
             std::to_string(mesh.faces.size()) + " faces\n";
  for (Index v = 0; v < positions.rows(); ++v) {
    content += 'v';
    for (int axis = 0; axis < 3; ++axis) {
      content += ' ';
      appendNumber(&content, positions(v, axis));
    }
    content += '\n';
  }
  for (Index t = 0; t < mesh.texcoords.rows(); ++t) {
    content += "vt ";
    appendNumber(&content, mesh.texcoords(t, 0));
    content += ' ';
    appendNumber(&content, mesh.texcoords(t, 1));
    content += '\n';
  }
  for (Index f = 0; f < mesh.faces.size(); ++f) {
    content += 'f';
    for (Index corner = 0; corner < mesh.faces.degree(f); ++corner) {
      content += ' ';
      appendNumber(&content, mesh.faces.vertex(f, corner) + 1);
      if (withTexcoords) {
        content += '/';
        appendNumber(&content, mesh.faceTexcoords.vertex(f, corner) + 1);
      }
    }
    content += '\n';
  }
  writeFileAtomically(path, content);
}

std::vector<Pin> parsePins(const std::string& text, const std::string& name) {
  std::vector<Pin> pins;
  std::vector<std::string_view> fields;
  LineReader lines(text);
  std::string_view line;
  while (lines.next(&line)) {
    if (!splitPinFields(line, &fields)) {
      throwAt(name, lines.number(),
              "expected 'index x y z [weight]' (a comma leaves a field empty)");
    }
    if (fields.empty()) continue;
    if (fields.size() != 4 && fields.size() != 5) {
      throwAt(name, lines.number(),
              "expected 'index x y z [weight]', found " +
                  countOf(static_cast<Index>(fields.size()), "field", "fields"));
    }
    pins.push_back(parsePin(fields, name, lines.number()));
  }
  return pins;
}

std::vector<Pin> readPins(const std::string& path) { return parsePins(readFile(path), path); }

}  // namespace moebius
