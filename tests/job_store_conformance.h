// The JobStore conformance suite: what every implementation of the
// contract in server/job_store.h must do, as value-parameterized tests over
// a factory that opens the store (tests/job_store_conformance_test.cc holds
// the tests and instantiates them for the SQLite store and the wrappers).
// Another implementation runs the same tests with one line in its own test
// file:
//
//   INSTANTIATE_TEST_SUITE_P(Postgres, JobStoreConformanceTest,
//                            ::testing::Values(JobStoreFactory{"Postgres", OpenTestPostgres}),
//                            JobStoreFactoryName);
//
// The tests use the public interface only: the store's own files, tables
// or rows are the business of its own test file (tests/job_store_test.cc
// for SQLite).
#ifndef RPGPE_TESTS_JOB_STORE_CONFORMANCE_H_
#define RPGPE_TESTS_JOB_STORE_CONFORMANCE_H_

#include <unistd.h>

#include <filesystem>
#include <functional>
#include <memory>
#include <string>
#include <system_error>

#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "gtest/gtest.h"
#include "server/job_store.h"

namespace rpgpe {

struct JobStoreFactory {
  std::string name;  // the instantiation's name in test names ([A-Za-z0-9_])
  // Opens the store kept in `dir`: an empty directory of the test's own the
  // first time, the same directory again on Reopen().
  std::function<absl::StatusOr<std::unique_ptr<JobStore>>(const std::string& dir)> open;
  // Whether a store opened again on `dir` holds what was written before (a
  // restart); false for an in-memory store, whose Reopen() keeps the open
  // store.
  bool persistent = true;
};

inline std::string JobStoreFactoryName(const ::testing::TestParamInfo<JobStoreFactory>& info) {
  return info.param.name;
}

class JobStoreConformanceTest : public ::testing::TestWithParam<JobStoreFactory> {
 protected:
  void SetUp() override {
    const ::testing::TestInfo* info = ::testing::UnitTest::GetInstance()->current_test_info();
    std::string name = absl::StrCat(info->test_suite_name(), "_", info->name());
    for (char& c : name) {
      if (c == '/') c = '_';
    }
    dir_ = std::filesystem::path(::testing::TempDir()) /
           absl::StrCat("job_store_conformance_", getpid(), "_", name);
    std::filesystem::remove_all(dir_);
    std::filesystem::create_directories(dir_);
    Open();
  }
  void TearDown() override {
    store_.reset();
    std::error_code ignored;
    std::filesystem::remove_all(dir_, ignored);
  }

  // Closes the store and opens it again (a coordinator's restart) when it
  // is persistent; otherwise keeps it open.
  void Reopen() {
    if (!GetParam().persistent) return;
    store_.reset();
    Open();
  }

  // The id CreateJob gives the n-th job of the store.
  std::string Id(int n) const { return absl::StrCat("j-", store_->id_prefix(), "-", n); }

  std::filesystem::path dir_;
  std::unique_ptr<JobStore> store_;  // never null during a test

 private:
  void Open() {
    absl::StatusOr<std::unique_ptr<JobStore>> store = GetParam().open(dir_.string());
    ASSERT_TRUE(store.ok()) << store.status();
    store_ = *std::move(store);
  }
};

}  // namespace rpgpe

#endif  // RPGPE_TESTS_JOB_STORE_CONFORMANCE_H_
