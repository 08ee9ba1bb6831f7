# One recorded trial of a campaign, as kept in the campaign's index.

uint64 trial_id
string bag                # bag folder, relative to the campaign folder
string outcome
uint64 message_count
builtin_interfaces/Time start
builtin_interfaces/Time end
