// Tests of OBJ and pin-file reading and writing (moebius/io.h).
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <functional>
#include <limits>
#include <map>
#include <random>
#include <string>
#include <vector>

#include "moebius/io.h"

namespace moebius {
namespace {

namespace fs = std::filesystem;

std::string sharedDir() {
#ifdef MOEBIUS_SHARED_DIR
  return MOEBIUS_SHARED_DIR;
#else
  return "";
#endif
}

/// Skips the calling test when the shared meshes and cases are not there.
#define SKIP_WITHOUT_SHARED_DIR()                                              \
  do {                                                                         \
    if (sharedDir().empty() || !fs::is_directory(sharedDir() + "/meshes")) {   \
      GTEST_SKIP() << "shared test data not found at '" << sharedDir() << "'"; \
    }                                                                          \
  } while (false)

/// Success when `parse` throws a ParseError whose message starts with `prefix` and contains
/// `fragment`; anything else (no exception, another exception, other text) is a failure.
::testing::AssertionResult throwsParseError(const std::function<void()>& parse,
                                            const std::string& prefix,
                                            const std::string& fragment) {
  try {
    parse();
  } catch (const ParseError& error) {
    const std::string message = error.what();
    if (message.rfind(prefix, 0) == 0 && message.find(fragment) != std::string::npos) {
      return ::testing::AssertionSuccess() << message;
    }
    return ::testing::AssertionFailure() << "message \"" << message << "\" does not start with \""
                                         << prefix << "\" or lacks \"" << fragment << "\"";
  } catch (const std::exception& error) {
    return ::testing::AssertionFailure() << "not a ParseError: " << error.what();
  }
  return ::testing::AssertionFailure() << "no exception";
}

/// parseObj(text, "rest.obj") fails on `line` with `fragment` in the message.
::testing::AssertionResult objFails(const std::string& text, int line,
                                    const std::string& fragment) {
  return throwsParseError([&] { parseObj(text, "rest.obj"); },
                          "rest.obj:" + std::to_string(line) + ": ", fragment);
}

/// parsePins(text, "pins.csv") fails on `line` with `fragment` in the message.
::testing::AssertionResult pinsFail(const std::string& text, int line,
                                    const std::string& fragment) {
  return throwsParseError([&] { parsePins(text, "pins.csv"); },
                          "pins.csv:" + std::to_string(line) + ": ", fragment);
}

/// The exact message of the ParseError that `parse` throws, or "" when it throws none.
std::string parseErrorMessage(const std::function<void()>& parse) {
  try {
    parse();
  } catch (const ParseError& error) {
    return error.what();
  }
  return "";
}

void writeTextFile(const std::string& path, const std::string& text) {
  std::FILE* file = std::fopen(path.c_str(), "wb");
  ASSERT_NE(file, nullptr) << path;
  std::fputs(text.c_str(), file);
  std::fclose(file);
}

bool bitwiseEqual(const double* a, const double* b, size_t count) {
  return count == 0 || std::memcmp(a, b, count * sizeof(double)) == 0;
}

/// A fresh directory for the files of one test, removed afterwards.
class IoTest : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    directory_ = fs::temp_directory_path() /
                 ("moebius_io_" + std::to_string(::getpid()) + "_" + info->name());
    fs::remove_all(directory_);
    fs::create_directories(directory_);
  }
  void TearDown() override {
    std::error_code ignored;
    fs::remove_all(directory_, ignored);
  }

  std::string pathOf(const std::string& name) const { return (directory_ / name).string(); }

  std::vector<std::string> filesInDirectory() const {
    std::vector<std::string> names;
    for (const auto& entry : fs::directory_iterator(directory_)) {
      names.push_back(entry.path().filename().string());
    }
    return names;
  }

  fs::path directory_;
};

/// A polygon mesh with triangles, quads, a pentagon and a hexagon, awkward coordinates (negative
/// zero, subnormals, extremes, non-terminating binary fractions) and texture coordinates with
/// seams, so vt indices differ from v indices.
ObjMesh makeTexturedPolygonMesh() {
  constexpr int kColumns = 7;
  constexpr int kRows = 5;
  std::mt19937_64 random(20240607);
  std::uniform_real_distribution<double> unit(-1.0, 1.0);
  std::uniform_int_distribution<int> exponent(-300, 300);

  ObjMesh mesh;
  const int numGrid = kColumns * kRows;
  mesh.positions.resize(numGrid + 6, 3);
  for (int v = 0; v < mesh.positions.rows(); ++v) {
    for (int axis = 0; axis < 3; ++axis) {
      mesh.positions(v, axis) = unit(random) * std::pow(10.0, exponent(random));
    }
  }
  mesh.positions.row(0) << -0.0, std::numeric_limits<double>::denorm_min(),
      std::numeric_limits<double>::max();
  mesh.positions.row(1) << 1.0 / 3.0, -std::numeric_limits<double>::min(), 0.1;
  mesh.positions.row(2) << 2.0 / 3.0, -std::numeric_limits<double>::lowest(), 1e-320;

  const auto grid = [&](int column, int row) { return Index{row * kColumns + column}; };
  std::vector<std::vector<Index>> faces;
  for (int row = 0; row + 1 < kRows; ++row) {
    for (int column = 0; column + 1 < kColumns; ++column) {
      const Index a = grid(column, row), b = grid(column + 1, row);
      const Index c = grid(column + 1, row + 1), d = grid(column, row + 1);
      if ((row + column) % 3 == 0) {
        faces.push_back({a, b, c});
        faces.push_back({a, c, d});
      } else {
        faces.push_back({a, b, c, d});
      }
    }
  }
  faces.push_back({numGrid + 0, numGrid + 1, numGrid + 2, numGrid + 3, numGrid + 4});
  faces.push_back({numGrid + 5, numGrid + 4, numGrid + 3, numGrid + 2, numGrid + 1, numGrid + 0});
  for (const auto& face : faces) mesh.faces.add(face);

  // Every corner its own texture coordinate: the layout of a UV map cut along every edge.
  std::vector<double> uv;
  for (const auto& face : faces) {
    std::vector<Index> corners;
    for (size_t corner = 0; corner < face.size(); ++corner) {
      corners.push_back(static_cast<Index>(uv.size() / 2));
      uv.push_back(unit(random) * 0.5 + 0.5);
      uv.push_back(unit(random) * 0.5 + 0.5);
    }
    mesh.faceTexcoords.add(corners);
  }
  mesh.texcoords.resize(static_cast<Index>(uv.size() / 2), 2);
  std::memcpy(mesh.texcoords.data(), uv.data(), uv.size() * sizeof(double));
  return mesh;
}

TEST_F(IoTest, RoundTripKeepsPositionsBitwiseFacesAndTexcoords) {
  const ObjMesh mesh = makeTexturedPolygonMesh();
  const std::string path = pathOf("round_trip.obj");
  writeObj(path, mesh, mesh.positions);
  const ObjMesh read = readObj(path);

  ASSERT_EQ(read.positions.rows(), mesh.positions.rows());
  EXPECT_TRUE(bitwiseEqual(read.positions.data(), mesh.positions.data(), mesh.positions.size()));
  EXPECT_TRUE(std::signbit(read.positions(0, 0)));
  EXPECT_EQ(read.faces.offsets, mesh.faces.offsets);
  EXPECT_EQ(read.faces.indices, mesh.faces.indices);
  ASSERT_EQ(read.texcoords.rows(), mesh.texcoords.rows());
  EXPECT_TRUE(bitwiseEqual(read.texcoords.data(), mesh.texcoords.data(), mesh.texcoords.size()));
  EXPECT_EQ(read.faceTexcoords.offsets, mesh.faceTexcoords.offsets);
  EXPECT_EQ(read.faceTexcoords.indices, mesh.faceTexcoords.indices);
  EXPECT_EQ(filesInDirectory(), std::vector<std::string>{"round_trip.obj"});
}

TEST_F(IoTest, WritesGivenPositionsWithTheFacesOfTheMesh) {
  ObjMesh mesh;
  mesh.positions.resize(4, 3);
  mesh.positions << 0, 0, 0, 1, 0, 0, 1, 1, 0, 0, 1, 0;
  mesh.faces.add({0, 1, 2, 3});
  Positions deformed = mesh.positions * 2.5;
  deformed(3, 2) = -7.125;
  const std::string path = pathOf("deformed.obj");
  writeObj(path, mesh, deformed);
  const ObjMesh read = readObj(path);
  EXPECT_TRUE(bitwiseEqual(read.positions.data(), deformed.data(), deformed.size()));
  EXPECT_EQ(read.faces.indices, (std::vector<Index>{0, 1, 2, 3}));
  EXPECT_EQ(read.faceTexcoords.size(), 0);
  EXPECT_EQ(read.texcoords.rows(), 0);
}

TEST_F(IoTest, WriteReplacesAnExistingFile) {
  const std::string path = pathOf("out.obj");
  writeTextFile(path, "old contents\n");
  const ObjMesh mesh = makeTexturedPolygonMesh();
  writeObj(path, mesh, mesh.positions);
  EXPECT_EQ(readObj(path).faces.indices, mesh.faces.indices);
  EXPECT_EQ(filesInDirectory(), std::vector<std::string>{"out.obj"});
}

TEST_F(IoTest, WriteLeavesNoFileWhenTheDirectoryDoesNotExist) {
  const ObjMesh mesh = makeTexturedPolygonMesh();
  const std::string path = pathOf("no_such_directory/out.obj");
  try {
    writeObj(path, mesh, mesh.positions);
    ADD_FAILURE() << "writeObj did not throw";
  } catch (const ParseError& error) {
    ADD_FAILURE() << "an output failure is not a parse error: " << error.what();
  } catch (const Error& error) {
    EXPECT_NE(std::string(error.what()).find(path), std::string::npos) << error.what();
  }
  EXPECT_FALSE(fs::exists(path));
  EXPECT_TRUE(filesInDirectory().empty());
}

TEST_F(IoTest, WriteRemovesItsTemporaryFileWhenTheRenameFails) {
  const ObjMesh mesh = makeTexturedPolygonMesh();
  const std::string path = pathOf("a_directory");
  fs::create_directory(path);
  EXPECT_THROW(writeObj(path, mesh, mesh.positions), Error);
  EXPECT_EQ(filesInDirectory(), std::vector<std::string>{"a_directory"});
  EXPECT_TRUE(fs::is_empty(path));
}

TEST_F(IoTest, WriteRejectsPositionsOfAnotherSize) {
  const ObjMesh mesh = makeTexturedPolygonMesh();
  const Positions fewer = mesh.positions.topRows(mesh.positions.rows() - 1);
  EXPECT_THROW(writeObj(pathOf("out.obj"), mesh, fewer), InvalidArgumentError);
  EXPECT_TRUE(filesInDirectory().empty());
}

TEST_F(IoTest, WriteRejectsFacesOutOfRangeAndNonFinitePositions) {
  ObjMesh mesh = makeTexturedPolygonMesh();
  Positions positions = mesh.positions;
  positions(3, 1) = std::nan("");
  EXPECT_THROW(writeObj(pathOf("out.obj"), mesh, positions), InvalidArgumentError);
  mesh.faces.indices[2] = mesh.positions.rows();
  EXPECT_THROW(writeObj(pathOf("out.obj"), mesh, mesh.positions), InvalidArgumentError);
  ObjMesh badLayout = makeTexturedPolygonMesh();
  badLayout.faceTexcoords.offsets.pop_back();
  badLayout.faceTexcoords.offsets.back() =
      static_cast<Index>(badLayout.faceTexcoords.indices.size());
  EXPECT_THROW(writeObj(pathOf("out.obj"), badLayout, badLayout.positions), InvalidArgumentError);
  EXPECT_TRUE(filesInDirectory().empty());
}

TEST_F(IoTest, ReadMissingFileNamesItAndTheReason) {
  const std::string path = pathOf("missing.obj");
  EXPECT_EQ(parseErrorMessage([&] { readObj(path); }),
            path + ": cannot open file (No such file or directory)");
  EXPECT_TRUE(throwsParseError([&] { readPins(pathOf("missing.csv")); },
                               pathOf("missing.csv") + ": cannot open file (", ")"));
  EXPECT_TRUE(throwsParseError([&] { readObj(directory_.string()); },
                               directory_.string() + ": cannot open file (", "directory"));
}

TEST_F(IoTest, ReadFileErrorsNameThePathAndLine) {
  const std::string path = pathOf("bad.obj");
  writeTextFile(path, "v 1 2 3\nv 1 2\n");
  EXPECT_EQ(parseErrorMessage([&] { readObj(path); }),
            path + ":2: expected 3 coordinates after 'v'");
  const std::string pinsPath = pathOf("bad.csv");
  writeTextFile(pinsPath, "# i x y z\n0 1 2 3 4 5\n");
  EXPECT_TRUE(throwsParseError([&] { readPins(pinsPath); },
                               pinsPath + ":2: ", "expected 'index x y z [weight]'"));
}

// ---- OBJ syntax accepted ----

TEST_F(IoTest, ParsesAllFaceFormsToZeroBasedIndices) {
  const ObjMesh plain = parseObj(
      "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\n"
      "f 1 2 3\nf 1//1 3//1 4//1\n");
  EXPECT_EQ(plain.faces.offsets, (std::vector<Index>{0, 3, 6}));
  EXPECT_EQ(plain.faces.indices, (std::vector<Index>{0, 1, 2, 0, 2, 3}));
  EXPECT_EQ(plain.faceTexcoords.size(), 0);
  EXPECT_TRUE(plain.faceTexcoords.indices.empty());

  const ObjMesh textured = parseObj(
      "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvn 0 0 1\n"
      "f 1/3 2/2 3/1\nf 1/1/1 3/2/1 4/3/1\n");
  EXPECT_EQ(textured.faces.indices, (std::vector<Index>{0, 1, 2, 0, 2, 3}));
  EXPECT_EQ(textured.faceTexcoords.offsets, textured.faces.offsets);
  EXPECT_EQ(textured.faceTexcoords.indices, (std::vector<Index>{2, 1, 0, 0, 1, 2}));
  ASSERT_EQ(textured.texcoords.rows(), 3);
  EXPECT_EQ(textured.texcoords(2, 0), 1.0);
}

TEST_F(IoTest, ResolvesNegativeIndicesAgainstTheElementsReadSoFar) {
  const ObjMesh mesh = parseObj(
      "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf -3/-3 -2/-2 -1/-1\n"
      "v 0 0 1\nv 1 0 1\nv 0 1 1\nvt 5 5\nf -3/-1 -2/1 -1/-4\nf 1/1 -1/1 -5/1\n");
  EXPECT_EQ(mesh.faces.indices, (std::vector<Index>{0, 1, 2, 3, 4, 5, 0, 5, 1}));
  EXPECT_EQ(mesh.faceTexcoords.indices, (std::vector<Index>{0, 1, 2, 3, 0, 0, 0, 0, 0}));
}

TEST_F(IoTest, KeepsPolygonsOfAnyDegree) {
  const ObjMesh mesh = parseObj(
      "v 0 0 0\nv 1 0 0\nv 2 0 0\nv 2 1 0\nv 1 1 0\nv 0 1 0\n"
      "f 1 2 5 6\nf 2 3 4\nf 1 2 3 4 5 6\nf 6 5 4 3 2\n");
  EXPECT_EQ(mesh.faces.size(), 4);
  EXPECT_EQ(mesh.faces.degree(0), 4);
  EXPECT_EQ(mesh.faces.degree(1), 3);
  EXPECT_EQ(mesh.faces.degree(2), 6);
  EXPECT_EQ(mesh.faces.degree(3), 5);
  EXPECT_EQ(mesh.faces.vertex(3, 4), 1);
}

TEST_F(IoTest, IgnoresStatementsCommentsAndLayoutThatCarryNoGeometry) {
  const std::string text =
      "\xEF\xBB\xBF# exported by a tool\r\n"
      "mtllib scene.mtl\r\n"
      "o Cube\r\n"
      "\r\n"
      "   \t\r\n"
      "v\t1.5   2.5\t3.5   \r\n"
      "v 1 2 3 0.5 0.25 0.125   # with w and a colour\r\n"
      "  v  -.5 1e-3 -2E+2\r\n"
      "vn 0 0 1\r\n"
      "vp 0.5\r\n"
      "g group\r\n"
      "s off\r\n"
      "usemtl skin\r\n"
      "l 1 2\r\n"
      "p 1\r\n"
      "f 1//1 2//1 3//1 \t\r\n"
      "# the end, without a final newline";
  const ObjMesh mesh = parseObj(text);
  ASSERT_EQ(mesh.positions.rows(), 3);
  EXPECT_EQ(mesh.positions.row(0), Vector3(1.5, 2.5, 3.5).transpose());
  EXPECT_EQ(mesh.positions.row(1), Vector3(1, 2, 3).transpose());
  EXPECT_EQ(mesh.positions.row(2), Vector3(-0.5, 1e-3, -200).transpose());
  EXPECT_EQ(mesh.faces.indices, (std::vector<Index>{0, 1, 2}));
}

TEST_F(IoTest, ParsesTexcoordsWithOptionalComponents) {
  const ObjMesh mesh = parseObj("vt 0.25\nvt 0.5 0.75\nvt 0.125 0.375 1\n");
  ASSERT_EQ(mesh.texcoords.rows(), 3);
  EXPECT_EQ(mesh.texcoords(0, 0), 0.25);
  EXPECT_EQ(mesh.texcoords(0, 1), 0.0);
  EXPECT_EQ(mesh.texcoords(1, 1), 0.75);
  EXPECT_EQ(mesh.texcoords(2, 0), 0.125);
}

TEST_F(IoTest, ParsesRobustNumberSyntax) {
  const std::string longOne = "1." + std::string(5000, '0') + "1";
  const std::string tinyByDigits = "0." + std::string(5000, '0') + "1";
  const ObjMesh mesh = parseObj("v +2 1. 1e-400\nv -1e-400 " + longOne + " " + tinyByDigits +
                                "\nv 1e-99999999999999999999999 0 -0\n");
  ASSERT_EQ(mesh.positions.rows(), 3);
  EXPECT_EQ(mesh.positions(0, 0), 2.0);
  EXPECT_EQ(mesh.positions(0, 1), 1.0);
  EXPECT_EQ(mesh.positions(0, 2), 0.0);
  EXPECT_EQ(mesh.positions(1, 0), 0.0);
  EXPECT_TRUE(std::signbit(mesh.positions(1, 0)));
  EXPECT_EQ(mesh.positions(1, 1), 1.0);
  EXPECT_EQ(mesh.positions(1, 2), 0.0);
  EXPECT_EQ(mesh.positions(2, 0), 0.0);
  EXPECT_TRUE(std::signbit(mesh.positions(2, 2)));
}

TEST_F(IoTest, EmptyOrFacelessFilesAreNotParseErrors) {
  const ObjMesh empty = parseObj("");
  EXPECT_EQ(empty.positions.rows(), 0);
  EXPECT_EQ(empty.faces.size(), 0);
  EXPECT_EQ(empty.faceTexcoords.size(), 0);
  const ObjMesh pointsOnly = parseObj("# points\nv 1 2 3\n");
  EXPECT_EQ(pointsOnly.positions.rows(), 1);
  EXPECT_EQ(pointsOnly.faces.size(), 0);
}

// ---- OBJ errors: each names the file and line ----

const std::string kTriangle = "v 0 0 0\nv 1 0 0\nv 0 1 0\n";

TEST_F(IoTest, ObjErrorZeroIndex) {
  EXPECT_EQ(parseErrorMessage([&] { parseObj(kTriangle + "f 0 1 2\n", "rest.obj"); }),
            "rest.obj:4: face index 0 is invalid (OBJ indices start at 1)");
  EXPECT_TRUE(objFails(kTriangle + "vt 0 0\nf 1/0 2/1 3/1\n", 5, "texture index 0 is invalid"));
}

TEST_F(IoTest, ObjErrorVertexIndexOutOfRange) {
  EXPECT_EQ(parseErrorMessage([&] { parseObj(kTriangle + "f 1 2 900\n", "rest.obj"); }),
            "rest.obj:4: vertex index 900 is out of range (3 vertices so far)");
  EXPECT_TRUE(objFails(kTriangle + "f -4 -2 -1\n", 4, "vertex index -4 is out of range"));
  EXPECT_TRUE(objFails("v 0 0 0\nv 1 0 0\nf 1 2 3\nv 0 1 0\n", 3,
                       "vertex index 3 is out of range (2 vertices so far)"));
  EXPECT_TRUE(objFails("v 0 0 0\nf 1 1 2\n", 2, "(1 vertex so far)"));
}

TEST_F(IoTest, ObjErrorTexcoordAndNormalIndexOutOfRange) {
  EXPECT_TRUE(objFails(kTriangle + "vt 0 0\nf 1/1 2/2 3/1\n", 5,
                       "texture index 2 is out of range (1 texture coordinate so far)"));
  EXPECT_TRUE(objFails(kTriangle + "f 1/-2 2/1 3/1\nvt 0 0\n", 4, "texture index -2"));
  EXPECT_TRUE(objFails(kTriangle + "vn 0 0 1\nf 1//1 2//2 3//1\n", 5,
                       "normal index 2 is out of range (1 normal so far)"));
}

TEST_F(IoTest, ObjErrorIndexOverflowAndNonIntegers) {
  EXPECT_TRUE(objFails(kTriangle + "f 1 2 99999999999999999999\n", 4,
                       "vertex index '99999999999999999999' is out of range"));
  EXPECT_TRUE(objFails(kTriangle + "f -99999999999999999999 2 3\n", 4, "is out of range"));
  EXPECT_TRUE(objFails(kTriangle + "vt 0 0\nf 1/1 2/1 3/99999999999999999999999999\n", 5,
                       "texture index '999"));
  EXPECT_TRUE(objFails(kTriangle + "f 1 2 3.0\n", 4, "vertex index '3.0' is not an integer"));
  EXPECT_TRUE(objFails(kTriangle + "f 1 2 x\n", 4, "vertex index 'x' is not an integer"));
}

TEST_F(IoTest, ObjErrorMalformedFaceVertex) {
  for (const std::string corner : {"1/", "/1", "1//", "1/1/1/1", "1/1/", "//", "1///1"}) {
    EXPECT_TRUE(objFails(kTriangle + "vt 0 0\nvn 0 0 1\nf 1 2 " + corner + "\n", 6,
                         "invalid face vertex '" + corner + "'"))
        << corner;
  }
}

TEST_F(IoTest, ObjErrorFaceWithTooFewVertices) {
  EXPECT_TRUE(objFails(kTriangle + "f 1 2\n", 4, "face has 2 vertices (at least 3 needed)"));
  EXPECT_TRUE(objFails(kTriangle + "f\n", 4, "face has 0 vertices"));
}

TEST_F(IoTest, ObjErrorFacesMixingTexcoords) {
  const std::string head = kTriangle + "v 1 1 0\nvt 0 0\n";
  EXPECT_TRUE(objFails(head + "f 1/1 2/1 3/1\n\nf 2 4 3\n", 8,
                       "face has no texture coordinates but the face on line 6 has them"));
  EXPECT_TRUE(objFails(head + "f 1 2 3\nf 2/1 4/1 3/1\n", 7,
                       "face has texture coordinates but the face on line 6 has none"));
  EXPECT_TRUE(objFails(head + "f 1/1 2 3/1\n", 6,
                       "face mixes corners with and without texture coordinates"));
  EXPECT_TRUE(objFails(head + "f 1 2/1 3\n", 6, "face mixes corners"));
  EXPECT_TRUE(objFails(head + "vn 0 0 1\nf 1/1/1 2//1 3/1/1\n", 7, "face mixes corners"));
}

TEST_F(IoTest, ObjErrorTooFewCoordinates) {
  EXPECT_EQ(parseErrorMessage([&] { parseObj("v 1 2 3\n# c\nv 1 2\n", "rest.obj"); }),
            "rest.obj:3: expected 3 coordinates after 'v'");
  EXPECT_TRUE(objFails("v\n", 1, "expected 3 coordinates after 'v'"));
  EXPECT_TRUE(objFails("v 1 2 # 3\n", 1, "expected 3 coordinates after 'v'"));
  EXPECT_TRUE(objFails("vt\n", 1, "expected 1 coordinate after 'vt'"));
}

TEST_F(IoTest, ObjErrorInvalidNumbers) {
  EXPECT_TRUE(objFails("v 1.0abc 2 3\n", 1, "invalid number '1.0abc'"));
  EXPECT_TRUE(objFails("v 1 2 0x10\n", 1, "invalid number '0x10'"));
  EXPECT_TRUE(objFails("v 1 2 3 w\n", 1, "invalid number 'w'"));
  EXPECT_TRUE(objFails("v 1 2 3\nvt 0.5 .\n", 2, "invalid number '.'"));
  EXPECT_TRUE(objFails("v 1 2 1,5\n", 1, "invalid number '1,5'"));
  EXPECT_TRUE(objFails("v 1 2 --3\n", 1, "invalid number '--3'"));
  EXPECT_TRUE(objFails("v 1 2 +-3\n", 1, "invalid number '+-3'"));
  EXPECT_TRUE(objFails("v 1 2 1e\n", 1, "invalid number '1e'"));
  EXPECT_TRUE(objFails("v 1 2 1e999\n", 1, "number '1e999' is out of range"));
  EXPECT_TRUE(objFails("v 1 2 -" + std::string(400, '9') + "\n", 1, "is out of range"));
}

TEST_F(IoTest, ObjErrorNonFiniteCoordinates) {
  EXPECT_EQ(parseErrorMessage([&] { parseObj(kTriangle + "v 0 nan 0\n", "rest.obj"); }),
            "rest.obj:4: coordinate 'nan' of vertex 3 is not finite");
  EXPECT_TRUE(objFails("v -inf 0 0\n", 1, "coordinate '-inf' of vertex 0 is not finite"));
  EXPECT_TRUE(objFails("v 0 0 0\nvt 0 infinity\n", 2,
                       "coordinate 'infinity' of texture coordinate 0 is not finite"));
}

TEST_F(IoTest, ObjErrorUnknownStatementsAndBinaryJunk) {
  EXPECT_TRUE(objFails(kTriangle + "vx 1 2 3\n", 4, "unknown OBJ statement 'vx'"));
  EXPECT_TRUE(objFails("ply\nformat ascii 1.0\n", 1, "unknown OBJ statement 'ply'"));
  EXPECT_TRUE(objFails(std::string("v 1 2 3\n\x89PNG\x00\x01", 14), 2,
                       "unknown OBJ statement '\\x89PNG\\x00\\x01'"));
  EXPECT_TRUE(objFails(std::string("v 1 2 3\x00\n", 9), 1, "invalid number '3\\x00'"));
  EXPECT_TRUE(objFails(std::string("\x00", 1), 1, "unknown OBJ statement '\\x00'"));
  const std::string longToken(100000, 'q');
  const std::string message = parseErrorMessage([&] { parseObj(longToken, "rest.obj"); });
  EXPECT_EQ(message.rfind("rest.obj:1: unknown OBJ statement 'qqq", 0), 0u);
  EXPECT_LT(message.size(), 200u) << "a long token is shortened in the message";
}

// ---- Pin files ----

TEST_F(IoTest, ParsesPinsWithWhitespaceCommasAndComments) {
  const std::vector<Pin> pins = parsePins(
      "\xEF\xBB\xBF# index x y z\r\n"
      "\r\n"
      "   # indented comment\n"
      "0 1.5 -2 3\n"
      "\t12\t-.5\t1e-3\t+4  \n"
      "7,1,2,3\r\n"
      "8 , 4 ,5, 6   # trailing comment\n"
      "   \t  \n"
      "9 0 0 0");
  ASSERT_EQ(pins.size(), 5u);
  EXPECT_EQ(pins[0].vertex, 0);
  EXPECT_EQ(pins[0].target, Vector3(1.5, -2, 3));
  EXPECT_EQ(pins[1].vertex, 12);
  EXPECT_EQ(pins[1].target, Vector3(-0.5, 1e-3, 4));
  EXPECT_EQ(pins[2].vertex, 7);
  EXPECT_EQ(pins[2].target, Vector3(1, 2, 3));
  EXPECT_EQ(pins[3].vertex, 8);
  EXPECT_EQ(pins[3].target, Vector3(4, 5, 6));
  EXPECT_EQ(pins[4].vertex, 9);
  EXPECT_TRUE(parsePins("").empty());
  EXPECT_TRUE(parsePins("# only a comment\n\n").empty());
}

TEST_F(IoTest, PinErrorWrongNumberOfFields) {
  EXPECT_EQ(parseErrorMessage([] { parsePins("# i x y z\n5 1 2\n", "pins.csv"); }),
            "pins.csv:2: expected 'index x y z [weight]', found 3 fields");
  EXPECT_TRUE(
      pinsFail("1 2 3 4\n5 1 2 3 4 5\n", 2, "expected 'index x y z [weight]', found 6 fields"));
  EXPECT_TRUE(pinsFail("5\n", 1, "expected 'index x y z [weight]', found 1 field"));
  EXPECT_TRUE(pinsFail("5,1,,3\n", 1, "expected 'index x y z [weight]'"));
  EXPECT_TRUE(pinsFail(",5,1,2,3\n", 1, "expected 'index x y z [weight]'"));
  EXPECT_TRUE(pinsFail("5,1,2,3,\n", 1, "expected 'index x y z [weight]'"));
  EXPECT_TRUE(pinsFail("index,x,y,z\n", 1, "vertex index 'index' is not an integer"));
}

TEST_F(IoTest, PinErrorBadIndex) {
  EXPECT_EQ(parseErrorMessage([] { parsePins("-1 0 0 0\n", "pins.csv"); }),
            "pins.csv:1: vertex index -1 is negative");
  EXPECT_TRUE(pinsFail("1 0 0 0\n3.5 0 0 0\n", 2, "vertex index '3.5' is not an integer"));
  EXPECT_TRUE(pinsFail("1e3 0 0 0\n", 1, "vertex index '1e3' is not an integer"));
  EXPECT_TRUE(pinsFail("abc 0 0 0\n", 1, "vertex index 'abc' is not an integer"));
  EXPECT_TRUE(pinsFail("99999999999999999999 0 0 0\n", 1,
                       "vertex index '99999999999999999999' is too large"));
  EXPECT_TRUE(pinsFail("-99999999999999999999 0 0 0\n", 1, "is negative"));
}

TEST_F(IoTest, PinErrorBadCoordinates) {
  EXPECT_TRUE(pinsFail("1 0 0 0\n2 0 x 0\n", 2, "coordinate 'x' is not a number"));
  EXPECT_TRUE(pinsFail("2 0 0 1.0abc\n", 1, "coordinate '1.0abc' is not a number"));
  EXPECT_TRUE(pinsFail("2 0 0 1e999\n", 1, "coordinate '1e999' is out of range"));
  EXPECT_EQ(parseErrorMessage([] { parsePins("\n5 0 nan 0\n", "pins.csv"); }),
            "pins.csv:2: target of vertex 5 is not finite");
  EXPECT_TRUE(pinsFail("5 inf 0 0\n", 1, "target of vertex 5 is not finite"));
  EXPECT_TRUE(pinsFail("5 0 0 -INF\n", 1, "target of vertex 5 is not finite"));
}

// ---- The shared meshes and cases ----

struct SharedMesh {
  const char* file;
  Index vertices;
  Index faces;
  bool texcoords;
};

constexpr SharedMesh kSharedMeshes[] = {
    {"woody.obj", 694, 1267, false},         {"spot.obj", 2930, 5856, true},
    {"beast.obj", 32311, 32364, true},       {"cow.obj", 2903, 5804, false},
    {"cheburashka.obj", 6669, 13334, false}, {"suzanne.obj", 507, 500, false},
};

TEST_F(IoTest, ParsesAllSharedMeshes) {
  SKIP_WITHOUT_SHARED_DIR();
  for (const SharedMesh& expected : kSharedMeshes) {
    SCOPED_TRACE(expected.file);
    const ObjMesh mesh = readObj(sharedDir() + "/meshes/" + expected.file);
    EXPECT_EQ(mesh.positions.rows(), expected.vertices);
    EXPECT_EQ(mesh.faces.size(), expected.faces);
    EXPECT_TRUE(mesh.positions.allFinite());
    EXPECT_EQ(mesh.faceTexcoords.size(), expected.texcoords ? expected.faces : 0);
    EXPECT_EQ(mesh.texcoords.rows() > 0, expected.texcoords);
    if (expected.texcoords) {
      EXPECT_EQ(mesh.faceTexcoords.offsets, mesh.faces.offsets);
    }
    for (Index index : mesh.faces.indices) ASSERT_TRUE(index >= 0 && index < expected.vertices);
  }
}

TEST_F(IoTest, BeastKeepsItsMixedPolygons) {
  SKIP_WITHOUT_SHARED_DIR();
  const ObjMesh mesh = readObj(sharedDir() + "/meshes/beast.obj");
  std::map<Index, Index> facesOfDegree;
  for (Index f = 0; f < mesh.faces.size(); ++f) ++facesOfDegree[mesh.faces.degree(f)];
  EXPECT_EQ(facesOfDegree[3], 124);
  EXPECT_EQ(facesOfDegree[4], 32228);
  EXPECT_EQ(mesh.faces.size() - facesOfDegree[3] - facesOfDegree[4], 12);
  EXPECT_EQ(facesOfDegree.rbegin()->first, 6);
  EXPECT_EQ(mesh.texcoords.rows(), 33963);
  // First line "f 1/1 2/2 3/3 4/4" and the second "f 1/1 5/2529 6/2530 2/2".
  EXPECT_EQ(mesh.faceTexcoords.vertex(1, 1), 2528);
  EXPECT_EQ(mesh.faces.vertex(1, 1), 4);
}

TEST_F(IoTest, ParsesAllSharedCases) {
  SKIP_WITHOUT_SHARED_DIR();
  std::map<std::string, Index> verticesOfMesh;
  for (const SharedMesh& mesh : kSharedMeshes) {
    std::string stem = mesh.file;
    verticesOfMesh[stem.substr(0, stem.find('.'))] = mesh.vertices;
  }
  int numCases = 0;
  for (const auto& entry : fs::directory_iterator(sharedDir() + "/cases")) {
    if (entry.path().extension() != ".csv") continue;
    SCOPED_TRACE(entry.path().string());
    ++numCases;
    const std::vector<Pin> pins = readPins(entry.path().string());
    EXPECT_TRUE(pins.size() == 4 || pins.size() == 12) << pins.size() << " pins";
    const std::string stem = entry.path().stem().string();
    const auto mesh = verticesOfMesh.find(stem.substr(0, stem.find('_')));
    ASSERT_NE(mesh, verticesOfMesh.end()) << "no mesh for the case";
    for (const Pin& pin : pins) {
      EXPECT_TRUE(pin.vertex >= 0 && pin.vertex < mesh->second) << pin.vertex;
      EXPECT_TRUE(pin.target.allFinite());
    }
  }
  EXPECT_GE(numCases, 5);
}

// ---- Fuzzing: whatever the bytes, a ParseError or a consistent result ----

/// Failure unless `mesh` is internally consistent: faces in range, vt layout as faces or empty.
::testing::AssertionResult isConsistent(const ObjMesh& mesh) {
  const auto inRange = [](const PolygonList& list, Index count) {
    if (list.offsets.empty() || list.offsets.front() != 0 ||
        list.offsets.back() != static_cast<Index>(list.indices.size())) {
      return false;
    }
    for (Index f = 0; f < list.size(); ++f) {
      if (list.degree(f) < 3) return false;
    }
    for (Index index : list.indices) {
      if (index < 0 || index >= count) return false;
    }
    return true;
  };
  if (!mesh.positions.allFinite() || !mesh.texcoords.allFinite()) {
    return ::testing::AssertionFailure() << "non-finite numbers";
  }
  if (!inRange(mesh.faces, mesh.positions.rows())) {
    return ::testing::AssertionFailure() << "bad faces";
  }
  if (mesh.faceTexcoords.size() != 0 && (mesh.faceTexcoords.offsets != mesh.faces.offsets ||
                                         !inRange(mesh.faceTexcoords, mesh.texcoords.rows()))) {
    return ::testing::AssertionFailure() << "bad face texcoords";
  }
  return ::testing::AssertionSuccess();
}

std::string printable(const std::string& bytes) {
  std::string out;
  for (unsigned char c : bytes) {
    if (c >= 0x20 && c < 0x7f) {
      out += static_cast<char>(c);
    } else {
      char escaped[8];
      std::snprintf(escaped, sizeof escaped, "\\x%02x", c);
      out += escaped;
    }
  }
  return out;
}

/// Parses `input` as OBJ and as pins; fails on anything but success or a named ParseError.
/// Returns how many of the two parses succeeded, so a test can check it reaches deep paths.
int expectOnlyParseErrors(const std::string& input) {
  int successes = 0;
  try {
    EXPECT_TRUE(isConsistent(parseObj(input, "fuzz.obj"))) << printable(input);
    ++successes;
  } catch (const ParseError& error) {
    EXPECT_EQ(std::string(error.what()).rfind("fuzz.obj:", 0), 0u) << error.what();
  } catch (const std::exception& error) {
    ADD_FAILURE() << "parseObj threw " << error.what() << " for " << printable(input);
  }
  try {
    for (const Pin& pin : parsePins(input, "fuzz.csv")) {
      EXPECT_TRUE(pin.vertex >= 0 && pin.target.allFinite()) << printable(input);
    }
    ++successes;
  } catch (const ParseError& error) {
    EXPECT_EQ(std::string(error.what()).rfind("fuzz.csv:", 0), 0u) << error.what();
  } catch (const std::exception& error) {
    ADD_FAILURE() << "parsePins threw " << error.what() << " for " << printable(input);
  }
  return successes;
}

TEST_F(IoTest, FuzzRandomBytesGiveOnlyParseErrors) {
  std::mt19937 random(12345);
  const std::string objAlphabet = "vtfn/ -+0123456789.eE#\n\r\t,nai";
  std::uniform_int_distribution<int> length(0, 300);
  std::uniform_int_distribution<int> byte(0, 255);
  for (int trial = 0; trial < 3000; ++trial) {
    std::string input(length(random), '\0');
    const bool anyByte = trial % 2 == 0;
    for (char& c : input) {
      c = anyByte ? static_cast<char>(byte(random))
                  : objAlphabet[byte(random) % objAlphabet.size()];
    }
    expectOnlyParseErrors(input);
    if (HasFailure()) return;
  }
}

TEST_F(IoTest, FuzzMutatedValidFilesGiveOnlyParseErrors) {
  const std::string validObj =
      "# mesh\nmtllib m.mtl\nv 0 0 0\nv 1 0 0 1\nv 1 1 0\nv 0 1 0 0.5 0.5 0.5\nvt 0 0\nvt 1 0\n"
      "vt 1 1\nvn 0 0 1\ng g\nf 1/1/1 2/2/1 3/3/1\nf -4/-3 -2/-1 -1/-2\nf 1/1 3/3 4/2\n";
  const std::string validPins = "# index x y z\n0 1.5 2 3\n\n12, -1e-3, .5, +4\n3\t1\t2\t3\n";
  const std::vector<std::string> insertions = {"-1",
                                               "0",
                                               "99999999999999999999",
                                               "nan",
                                               "inf",
                                               "1e999",
                                               "/",
                                               "//",
                                               "\n",
                                               "\r",
                                               "#",
                                               ",",
                                               " ",
                                               std::string(1, '\0'),
                                               "f ",
                                               "v ",
                                               "vt ",
                                               "-",
                                               ".",
                                               "e",
                                               "\xff",
                                               "1e-400",
                                               std::string(2000, '9')};
  std::mt19937 random(777);
  int successes = 0;
  const auto uniform = [&](size_t count) {
    return std::uniform_int_distribution<size_t>(0, count - 1)(random);
  };
  for (int trial = 0; trial < 4000; ++trial) {
    std::string input = trial % 2 == 0 ? validObj : validPins;
    const size_t numMutations = 1 + uniform(6);
    for (size_t m = 0; m < numMutations; ++m) {
      const size_t position = uniform(input.size() + 1);
      switch (uniform(5)) {
        case 0:
          if (position < input.size()) input[position] = static_cast<char>(uniform(256));
          break;
        case 1:
          input.insert(position, insertions[uniform(insertions.size())]);
          break;
        case 2:
          input.erase(position, uniform(8));
          break;
        case 3:
          input.resize(position);
          break;
        default:
          input += input.substr(position, uniform(40));
          break;
      }
      if (input.empty()) input = "v";
    }
    successes += expectOnlyParseErrors(input);
    if (HasFailure()) return;
  }
  EXPECT_GT(successes, 400) << "mutations should leave some inputs valid";
}

TEST_F(IoTest, HugeLinesAndManyCornersAreHandled) {
  std::string manyCorners = kTriangle + "f";
  for (int corner = 0; corner < 200000; ++corner)
    manyCorners += " " + std::to_string(corner % 3 + 1);
  EXPECT_EQ(parseObj(manyCorners).faces.degree(0), 200000);
  EXPECT_TRUE(objFails("v 1 2 " + std::string(1 << 20, '7') + "\n", 1, "is out of range"));
  EXPECT_TRUE(
      objFails(kTriangle + "f 1 2 " + std::string(1 << 20, '7') + "\n", 4, "is out of range"));
  EXPECT_TRUE(pinsFail(std::string(1 << 20, '1') + " 0 0 0\n", 1, "is too large"));
}

}  // namespace
}  // namespace moebius
