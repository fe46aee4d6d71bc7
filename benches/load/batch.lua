-- wrk script: POST /v1/decisions/batch with QUERIES queries (default 100) for users drawn from
-- the whole population. Environment: TOKEN, USERS, QUERIES.
local token = os.getenv("TOKEN") or ""
local users = tonumber(os.getenv("USERS") or "100000")
local queries = tonumber(os.getenv("QUERIES") or "100")

function init(args)
  math.randomseed(os.time() + math.random(1000))
end

function request()
  local items = {}
  for i = 1, queries do
    items[i] = string.format(
      '{"user_id":"user-%d","context":{"front_gap_m":%d,"rear_gap_m":%d,"rear_speed_kph":%d}}',
      math.random(users), 40 + math.random(0, 40), 10 + math.random(0, 50), 80 + math.random(0, 20))
  end
  return wrk.format("POST", "/v1/decisions/batch",
    { ["Content-Type"] = "application/json", ["Authorization"] = "Bearer " .. token },
    '{"queries":[' .. table.concat(items, ",") .. ']}')
end
