# One event in the life of a trial, published by a cell's trial runner on /trial_events.
# The bag recorder starts a trial's bag on TRIAL_STARTED and closes it on TRIAL_ENDED.
# COMMAND_RESENT: a driver answered a command that had no effect and the runner sent it again;
# `reason` is the resend as JSON (driver, command, attempt, attempts, took_effect, evidence,
# evidence_before; regrasp_cell.campaign.effects.Resend).

uint8 TRIAL_STARTED = 0
uint8 STATE_ENTERED = 1
uint8 TRIAL_ENDED = 2
uint8 CAMPAIGN_ENDED = 3
uint8 COMMAND_RESENT = 4

builtin_interfaces/Time stamp
string cell               # e.g. "regrasp"
string campaign           # campaign name (folder under the bag root)
uint64 trial_id           # 0-based, unique within the campaign
uint8 kind                # one of the constants above
string state              # FSM state entered (STATE_ENTERED) or the state at the end
string outcome            # set on TRIAL_ENDED, e.g. "grasped", "dropped_on_platform", "lost"
string reason             # why: a failure reason or the transition's trigger
uint64 seed               # the trial's random seed
string runner_id          # the publishing runner process (a random id per process); empty: a
                          # publisher without one, recorded only while no runner is bound
uint64 sequence           # 0, 1, 2, ... per runner_id: the recorder ignores an event of its
                          # runner whose sequence is not above the last one it accepted
