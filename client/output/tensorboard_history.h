// `rpgpe history JOB --output tensorboard --tensorboard-dir DIR`: a job's
// committed history as a TensorBoard event file (client/output/tensorboard.h).
#ifndef RPGPE_CLIENT_OUTPUT_TENSORBOARD_HISTORY_H_
#define RPGPE_CLIENT_OUTPUT_TENSORBOARD_HISTORY_H_

#include <string>

#include "service/job_service.h"

namespace rpgpe {

// Streams job `id`'s history (only the fields the scalars need) into a new
// event file in `dir` and prints its path; returns the exit code (2 for a
// bad directory or a rejected call, as the other commands). Event wall
// times: the time the file was opened plus the running sum of the records'
// `seconds`, so TensorBoard's "relative" axis shows training time.
int HistoryToTensorBoard(JobService& client, const std::string& id, const std::string& dir);

// This machine's host name, for the event file's name ("localhost" when
// unknown).
std::string EventFileHost();

}  // namespace rpgpe

#endif  // RPGPE_CLIENT_OUTPUT_TENSORBOARD_HISTORY_H_
