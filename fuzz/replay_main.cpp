// Runs a fuzz target's LLVMFuzzerTestOneInput on files and folders without libFuzzer, so the
// seed corpora replay as ordinary ctest cases (fuzz_corpus.*) in every build, ASan included.
#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size);

namespace {

void replayFile(const std::filesystem::path& path) {
  std::ifstream file(path, std::ios::binary);
  const std::vector<char> bytes((std::istreambuf_iterator<char>(file)),
                                std::istreambuf_iterator<char>());
  LLVMFuzzerTestOneInput(reinterpret_cast<const std::uint8_t*>(bytes.data()), bytes.size());
}

}  // namespace

int main(int argc, char** argv) {
  std::size_t replayed = 0;
  for (int arg = 1; arg < argc; ++arg) {
    std::vector<std::filesystem::path> inputs;
    if (std::filesystem::is_directory(argv[arg])) {
      for (const auto& entry : std::filesystem::directory_iterator(argv[arg])) {
        if (entry.is_regular_file()) inputs.push_back(entry.path());
      }
      std::sort(inputs.begin(), inputs.end());
    } else {
      inputs.emplace_back(argv[arg]);
    }
    for (const auto& input : inputs) {
      replayFile(input);
      ++replayed;
    }
  }
  std::printf("replayed %zu inputs without a failure\n", replayed);
  // An empty corpus would make the test pass without testing anything.
  return replayed > 0 ? 0 : 1;
}
