"""GET /: the dashboard, one self-contained page fed by the /api/v1/events stream.

It shows the current mission (state, step, tasks with their coalitions and progress), the
coalitions with their maximum cost, every robot (alive, role, task, position, counters)
and the latest events and warnings. It is read-only: no token is needed or stored. The
page is embedded here so the package ships it without package-data configuration.
"""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import HTMLResponse

router = APIRouter(tags=["dashboard"])

PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>mrcf commander</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<style>
 body{font:14px system-ui,sans-serif;margin:1.5em;color:#222}
 h1{font-size:1.3em;margin:0 0 .3em} h2{font-size:1.05em;margin:1.2em 0 .4em}
 table{border-collapse:collapse;min-width:40%} td,th{padding:2px 10px;text-align:left}
 th{border-bottom:1px solid #999} tr:nth-child(even){background:#f4f4f4}
 .free{color:#888}.auctioned{color:#a60}.executing{color:#06c;font-weight:600}
 .achieved{color:#080}.dead{color:#b00}.warn{color:#b00}
 #status{color:#666} #log{font:12px monospace;max-height:20em;overflow:auto}
 progress{width:8em}
</style></head><body>
<h1>mrcf mission commander <span id="status">connecting…</span></h1>
<div id="mission"></div>
<h2>Coalitions</h2><div id="coalitions"></div>
<h2>Robots</h2><div id="robots"></div>
<h2>Events</h2><div id="log"></div>
<script>
const st={robots:{},coalitions:[],mission:null};const log=[];
const ent={'&':'&amp;','<':'&lt;','>':'&gt;','"':'&quot;'};
const esc=v=>String(v??'').replace(/[&<>"]/g,c=>ent[c]);
const table=(cols,rows)=>'<table><tr>'+cols.map(c=>'<th>'+esc(c)+'</th>').join('')+'</tr>'+
  rows.map(r=>'<tr>'+r.map(c=>'<td>'+c+'</td>').join('')+'</tr>').join('')+'</table>';
function render(){
  const m=st.mission;
  document.getElementById('mission').innerHTML=!m?'<p>No mission yet.</p>':
   `<p><b>${esc(m.name)}</b> (${esc(m.id)}): <span class="${esc(m.state)}">${esc(m.state)}</span>
    ${m.reason?'— '+esc(m.reason):''}<br>step ${m.steps} · ${m.achieved}/${m.tasks.length} achieved
    · active time ${m.active_time} · ${m.elapsed_s.toFixed(1)} s · ${m.messages} messages
    · ${m.dropped} dropped · ${m.warnings} warnings</p>`+
   table(['task','kind','state','leader','members','progress'],m.tasks.map(t=>[esc(t.id),esc(t.kind),
    `<span class="${t.state}">${t.state}</span>`,esc(t.leader),esc(t.members.join(', ')),
    `<progress max="${t.work}" value="${t.progress}"></progress> ${t.progress}/${t.work}`]));
  document.getElementById('coalitions').innerHTML=!st.coalitions.length?'<p>None.</p>':
   table(['task','leader','members','max cost'],st.coalitions.map(c=>[esc(c.task),esc(c.leader),
    esc(c.members.join(', ')),c.max_cost.toFixed(2)]));
  const rs=Object.values(st.robots).sort((a,b)=>a.id.localeCompare(b.id));
  document.getElementById('robots').innerHTML=table(['robot','alive','role','task','position',
   'capabilities','sent','dropped','warnings','seen'],rs.map(r=>[esc(r.id),
   r.alive?(r.healthy?'yes':'<span class="warn">malfunction</span>')
    :'<span class="dead">dead</span>',
   esc(r.role),esc(r.task),r.position?r.position.map(x=>x.toFixed(1)).join(', '):'',
   esc(r.capabilities.join(', ')),r.sent,r.dropped,r.warnings,r.last_seen.toFixed(1)+' s ago']));
  document.getElementById('log').innerHTML=
   log.map(l=>'<div class="'+l[0]+'">'+esc(l[1])+'</div>').join('');
}
function note(cls,d){
  log.unshift([cls,new Date().toLocaleTimeString()+' '+JSON.stringify(d)]);
  log.length=Math.min(log.length,200);
}
const es=new EventSource('api/v1/events');let pending=false;
const later=()=>{if(!pending){pending=true;setTimeout(()=>{pending=false;render();},200);}};
es.onopen=()=>{document.getElementById('status').textContent='live';};
es.onerror=()=>{document.getElementById('status').textContent='reconnecting…';};
es.addEventListener('snapshot',e=>{const d=JSON.parse(e.data);st.robots={};
  d.robots.forEach(r=>st.robots[r.id]=r);st.coalitions=d.coalitions;st.mission=d.mission;render();});
es.addEventListener('robot',e=>{const r=JSON.parse(e.data);st.robots[r.id]=r;later();});
es.addEventListener('coalition',e=>{st.coalitions=JSON.parse(e.data).coalitions;later();});
es.addEventListener('mission',e=>{st.mission=JSON.parse(e.data);later();});
es.addEventListener('event',e=>{note('',JSON.parse(e.data));later();});
es.addEventListener('warning',e=>{note('warn',JSON.parse(e.data));later();});
</script></body></html>
"""


@router.get("/", response_class=HTMLResponse, include_in_schema=False)
async def dashboard() -> HTMLResponse:
    return HTMLResponse(PAGE)
